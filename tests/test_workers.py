"""The process pool behind every `-w N` stage: workers never outlive their parent."""

import os
import signal
import subprocess
import sys
import textwrap
import time

# a parent that starts a 2-worker pool, puts each worker into a 2-minute item, prints their pids
PARENT = textwrap.dedent("""
    import sys, time
    from pipelines.workers import OrderedPool
    pool = OrderedPool(time.sleep, lambda item, why: None, workers=2)
    for _ in range(4):
        pool.submit(120)
    time.sleep(4)                      # both workers started and sleeping in their item
    print(*pool._pool._processes, flush=True)
    time.sleep(600)
""")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"   # an unreaped zombie has exited
    except FileNotFoundError:
        return False


def test_workers_exit_when_the_parent_is_killed():
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True,
                              cwd=os.path.dirname(os.path.dirname(__file__)))
    workers: list[int] = []
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(p) for p in workers)
        os.kill(parent.pid, signal.SIGKILL)               # no clean-up runs in the parent
        parent.wait()
        deadline = time.monotonic() + 10
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(p) for p in workers), "a worker outlived its killed parent"
    finally:
        parent.kill()
        for p in workers:                                 # never leave one behind, pass or fail
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_one_writer_per_run_directory_and_a_killed_holder_frees_it(tmp_path):
    """A training run into a directory another process trains into is refused before it writes;
    the lock dies with its holder (kill -9), so a rerun is never blocked by a stale lock."""
    import pytest

    from demojepa.config import OptimConfig, RunConfig
    from demojepa.train.loop import fit
    from pipelines.locking import DirectoryBusy, lock_directory

    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from pipelines.locking import lock_directory
        lock_directory({str(tmp_path)!r}, "run directory")
        print("locked", flush=True)
        time.sleep(600)
    """)], stdout=subprocess.PIPE, text=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(DirectoryBusy, match="in use by another process"):
            fit(None, [], OptimConfig(), RunConfig(), tmp_path, {})      # refused before any use of its inputs
        assert list(tmp_path.iterdir()) == []                            # nothing written
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
        os.close(lock_directory(tmp_path, "run directory"))              # free again
    finally:
        holder.kill()


def test_a_run_recorded_before_a_config_field_existed_still_resumes():
    """fit compares a checkpoint's config with the fields added since filled at their defaults: an
    older run resumes; a recorded value that differs is still a difference."""
    from demojepa.config import load_config, with_new_defaults
    from demojepa.train.loop import _config_diff

    now = {"stage": "stage0", **load_config("tiny").to_dict()}
    old = {**now, "plan": {k: v for k, v in now["plan"].items() if k not in ("gripper", "gripper_toggle")}}
    assert _config_diff(old, now) and not _config_diff(with_new_defaults(old), now)
    changed = {**now, "plan": {**now["plan"], "samples": 7}}
    assert _config_diff(with_new_defaults(changed), now) == [f"plan.samples: 7 -> {now['plan']['samples']}"]


def test_an_unordered_pool_returns_each_result_as_it_finishes():
    """Results that carry their own key (an evaluation's rollouts) come back as they finish: a slow
    first item holds none of the later ones back, as it does in submission order."""
    from pipelines.workers import OrderedPool

    for ordered in (True, False):
        pool = OrderedPool(time.sleep, lambda item, why: None, workers=2, ordered=ordered)
        try:
            for s in (2.0, 0.01, 0.01):
                pool.submit(s)
            first = [i for i, _, _ in pool.ready()]
            rest = []
            while pool.pending:
                rest += [i for i, _, _ in pool.ready()]
        finally:
            pool.close()
        if ordered:
            assert first == [0, 1, 2] and rest == []
        else:
            assert first[0] == 1 and 0 not in first and sorted(first + rest) == [0, 1, 2]
