"""Parallel work: threads for per-pair and per-view loops, worker processes for whole runs.

Threads (:func:`map_in_threads`) serve loops whose work is OpenCV or numpy, which
release the GIL: GVP's pair verification, SIFT, the classical front end's two-view
geometry, the focal sweep's starts. Each item seeds its own random generator (OpenCV's
is per thread), so the results do not depend on the number of threads.

Worker processes serve runs that share nothing: started once, reused by every call.

A worker is a fresh Python (``spawn``: a forked torch with live threads can deadlock)
that imports torch and gmsfm-lite, about 3 s on a laptop CPU. A notebook that runs the
methods of section 1 and then an ablation pays that once, not once per cell: the pool
for a given number of workers lives until the interpreter exits. Every worker runs torch
on one thread — the processes are the parallelism — and every run is deterministic, so
a result does not depend on which worker made it.
"""

from __future__ import annotations

import atexit
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from .errors import ConfigError, GmsfmError

_pools: dict[int, ProcessPoolExecutor] = {}


def check_count(value, name: str = "workers") -> None:
    """ConfigError unless ``value`` is an int >= 1 (a number of workers or threads)."""
    if not (isinstance(value, int) and value >= 1):
        raise ConfigError(f"{name} must be at least 1, got {value!r}")


def map_in_threads(fn, items, threads: int | None = None):
    """Yield ``fn(item)`` for each of ``items``, in order, computed on ``threads`` threads.

    ``threads`` defaults to ``torch.get_num_threads()``, the cores this process may use
    (one in the worker processes below, so runs in workers do not oversubscribe).
    """
    import torch

    threads = torch.get_num_threads() if threads is None else threads
    check_count(threads, "threads")
    items = list(items)
    if threads == 1 or len(items) < 2:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(min(threads, len(items))) as pool:
        yield from pool.map(fn, items)


def _one_thread() -> None:
    """Worker start-up: one torch thread per process; Ctrl-C is the parent's to handle."""
    import signal

    import torch

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # else every idle worker prints a traceback
    torch.set_num_threads(1)


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """The session's pool of ``workers`` processes (made on first use; a broken one is replaced)."""
    if not (isinstance(workers, int) and workers >= 2):
        raise ConfigError(f"a worker pool needs at least 2 workers, got {workers!r}")
    pool = _pools.get(workers)
    if pool is None or getattr(pool, "_broken", False):
        pool = ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), initializer=_one_thread)
        _pools[workers] = pool
    return pool


def map_in_workers(fn, calls: list[tuple], workers: int) -> list:
    """``[fn(*args) for args in calls]``, the calls spread over :func:`worker_pool` (in the order given).

    ``fn`` and its arguments travel to the workers by pickle, so ``fn`` must be a
    module-level function. A worker that dies raises :class:`~gmsfm_lite.errors.GmsfmError`
    saying so, and the next call starts a fresh pool.
    """
    pool, futures = worker_pool(workers), []
    try:
        futures = [pool.submit(fn, *args) for args in calls]
        return [f.result() for f in futures]
    except BrokenProcessPool:
        _pools.pop(workers, None)
        raise GmsfmError(
            "a worker process died before it finished: killed for memory, or started by a script whose "
            "top level does the work (spawned workers import the script again: put its work under "
            "`if __name__ == \"__main__\":`), or run with workers=1") from None
    except BaseException:  # e.g. Ctrl-C in a notebook: drop what has not started
        for f in futures:
            f.cancel()
        raise


@atexit.register
def _shut_down() -> None:
    for pool in _pools.values():
        pool.shutdown(wait=False, cancel_futures=True)
    _pools.clear()
