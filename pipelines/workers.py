"""Parallel work with results in submission order: local processes, Ray tasks, or this process.

Data stages (generation, retargeting) send one scene at a time to a worker and commit the results
from a single writing process *in submission order*, so a store's content does not depend on the
number of workers or on which worker finished first (work whose results carry their own key, an
evaluation's rollouts, may take them as they finish: `ordered=False`). `OrderedPool` hides the executor:

* `workers <= 1`: run in this process (easy to debug, no pickling);
* `workers > 1`: a `spawn` process pool (each worker keeps its own scene cache);
* `ray_address`: Ray tasks on a cluster (`"local"` starts Ray here).

A worker that dies (killed, out of memory) loses only its in-flight items: the pool is restarted and
they run again; an item in flight during two crashes becomes a failure. An exception raised by the
work function becomes a failure too, never a crash of the run. A worker whose parent dies (even by
`kill -9`, which runs no clean-up) exits within `PARENT_POLL_S`: a watchdog thread in every worker
sees the parent gone (`os.getppid()` changed), so no orphan keeps computing, writing or holding
memory beside the rerun.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

_STATE: dict[str, Any] = {}


class PoolError(ValueError):
    """The workers cannot be started (an unreachable Ray cluster)."""

PARENT_POLL_S = 0.5  # how often a worker checks that its parent is alive, seconds


def worker_cache(name: str, factory: Callable[[], Any]) -> Any:
    """A per-process object that work functions keep between items (a scene cache, say), made by
    `factory()` on first use in this process."""
    if name not in _STATE:
        _STATE[name] = factory()
    return _STATE[name]


def keyed_worker_cache(name: str, key: tuple, load: Callable[[], dict]) -> dict:
    """`worker_cache(name)` as a dict of what `load()` returns (with `key`), loaded again when a later
    item of this process brings another `key` (another run's models, say)."""
    cache = worker_cache(name, dict)
    if cache.get("key") != key:
        cache.clear()
        cache.update(load(), key=key)
    return cache


def _exit_with_parent(parent: int) -> None:
    """Watchdog loop of a worker: exit at once (no clean-up: the parent owns every output) when the
    process that started it is gone. An orphan is re-parented (to init or a subreaper), so its
    parent pid changes; polling it works where `prctl(PR_SET_PDEATHSIG)` is missing (macOS) and does
    not depend on which of the parent's threads spawned the worker."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _worker_init(parent: int) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    threading.Thread(target=_exit_with_parent, args=(parent,), name="parent-watchdog", daemon=True).start()


class _SerialPool:
    """Runs work in this process; quacks like an executor."""

    slots = 1

    def submit(self, fn, *args) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args))
        except BaseException as e:  # noqa: BLE001 - surfaced through the future
            f.set_exception(e)
        return f

    def shutdown(self, wait=True, cancel_futures=False):
        pass


class _ProcessPool(ProcessPoolExecutor):
    def __init__(self, workers: int):
        super().__init__(max_workers=workers, mp_context=mp.get_context("spawn"),
                         initializer=_worker_init, initargs=(os.getpid(),))
        self.slots = workers


class _RayPool:
    """Ray tasks behind the same submit/Future interface."""

    def __init__(self, address: str | None):
        import ray

        self.ray = ray
        if not ray.is_initialized():
            try:
                ray.init(address=address or None, ignore_reinit_error=True, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise PoolError(f"cannot connect to the Ray cluster at {address!r}: {' '.join(str(e).split())}") from None
        self._remote: dict[Callable, Any] = {}
        self.slots = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def submit(self, fn, *args) -> Future:
        if fn not in self._remote:
            self._remote[fn] = self.ray.remote(fn)
        return self._remote[fn].remote(*args).future()

    def shutdown(self, wait=True, cancel_futures=False):
        pass


def _make_executor(workers: int, ray_address: str | None):
    if ray_address is not None:
        return _RayPool(ray_address if ray_address != "local" else None)
    if workers <= 1:
        return _SerialPool()
    return _ProcessPool(workers)


class OrderedPool:
    """`fn(item)` on workers; `ready()` returns finished results in submission order.

    `failure(item, reason)` builds the result recorded for an item whose work raised (`reason` =
    "worker_error:<type>:<message>") or killed its worker twice ("worker_crash"). `fn` must be a
    module-level function (picklable). With `ordered=False`, `ready()` returns every result as soon
    as it has finished, whatever came before it: for work whose results carry their own key (an
    evaluation's rollouts), so one slow item does not hold back the logging of the rest, and a
    killed run loses only what was in flight.
    """

    def __init__(self, fn: Callable, failure: Callable[[Any, str], Any], *, workers: int = 1,
                 ray_address: str | None = None, ordered: bool = True):
        self.fn, self.failure, self.ordered = fn, failure, ordered
        self.workers, self.ray_address = workers, ray_address
        self._pool = _make_executor(workers, ray_address)
        self._items: list[Any] = []
        self._inflight: dict[Future, int] = {}
        self._done: dict[int, Any] = {}
        self._next = 0          # ordered: the next index to return
        self._returned = 0      # how many results ready() has returned
        self._crashes: Counter = Counter()

    @property
    def capacity(self) -> int:
        """How many items to keep in flight (twice the worker slots, so no worker idles)."""
        return 2 * self._pool.slots

    @property
    def in_flight(self) -> int:
        return len(self._inflight)

    @property
    def pending(self) -> bool:
        """Whether submitted items have not all been returned by `ready()` yet."""
        return self._returned < len(self._items)

    def submit(self, item: Any) -> int:
        idx = len(self._items)
        self._items.append(item)
        self._inflight[self._pool.submit(self.fn, item)] = idx
        return idx

    def ready(self) -> list[tuple[int, Any, Any]]:
        """Wait until the next item in order has finished; return every contiguous finished
        `(index, item, result)`, in submission order. Unordered: wait until any item has finished;
        return every finished one (by index)."""
        if self.ordered:
            while self._next not in self._done:
                self._collect()
            idx = []
            while self._next in self._done:
                idx.append(self._next)
                self._next += 1
        else:
            while not self._done:
                self._collect()
            idx = sorted(self._done)
        self._returned += len(idx)
        return [(i, self._items[i], self._done.pop(i)) for i in idx]

    def _collect(self) -> None:
        """Wait for at least one in-flight item to finish and record its result (a failure for an
        exception; a broken pool is restarted and its in-flight items rerun)."""
        if not self._inflight:
            raise RuntimeError("OrderedPool.ready() called with nothing pending")
        finished, _ = wait(list(self._inflight), return_when=FIRST_COMPLETED)
        broken = False
        for fut in finished:
            idx = self._inflight.pop(fut)
            try:
                self._done[idx] = fut.result()
            except BrokenProcessPool:
                broken = True
                self._inflight[fut] = idx  # rerun below with the rest of the in-flight work
            except Exception as e:  # noqa: BLE001 - a failed item, not a failed run
                self._done[idx] = self.failure(self._items[idx], f"worker_error:{type(e).__name__}:{e}")
        if broken:
            self._restart()

    def _restart(self) -> None:
        """A worker died: start a fresh pool and rerun its in-flight items (twice = failure)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = _make_executor(self.workers, self.ray_address)
        lost = sorted(self._inflight.values())
        self._inflight.clear()
        for idx in lost:
            self._crashes[idx] += 1
            if self._crashes[idx] >= 2:
                self._done[idx] = self.failure(self._items[idx], "worker_crash")
            else:
                self._inflight[self._pool.submit(self.fn, self._items[idx])] = idx

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
