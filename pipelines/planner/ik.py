"""Moved to `pipelines.ik`; this name stays only for `benchmarks/bench_retarget.py` (delete it once
that imports `pipelines.ik`)."""

from pipelines.ik import IKSolver, solve_with_restarts  # noqa: F401
