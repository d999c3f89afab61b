"""Parallel work: one thread policy, threads for per-pair and per-view loops, worker processes for whole runs.

The thread policy (:func:`apply_thread_policy`) is applied once, before the first of the
package's modules that compute is imported (``gmsfm_lite/__init__.py``), so the command line,
the library, the notebooks and the tests run with the same setting whoever calls:

* torch's intra-op threads: 1 by default, or ``$GMSFM_TORCH_THREADS``. These problems are
  small: a second torch thread gains little on an idle machine, and on a loaded one torch
  waits at every operation for a thread the OS has parked (``gmsfm-lite run`` of a clean
  orbit: 296.8 s on torch's default 2 threads against 11.2 s on 1, ``docs/benchmarks.md``);
* OpenCV's own threads: 1. The loops below already put one image or pair on each core;
* loop threads (:func:`map_in_threads`): the cores this process may use
  (``os.sched_getaffinity``), 1 in the worker processes.

numpy's BLAS threads are left as they are: the measured effect is nil (``docs/benchmarks.md``,
"One thread policy"), and changing them after numpy is loaded needs a package of its own.

Threads (:func:`map_in_threads`) serve loops whose work is OpenCV or numpy, which
release the GIL: GVP's pair verification, SIFT, the classical front end's two-view
geometry, the focal sweep's starts. Each item seeds its own random generator (OpenCV's
is per thread), so the results do not depend on the number of threads.

Worker processes serve runs that share nothing: started once, reused by every call.

A worker is a fresh Python (``spawn``: a forked torch with live threads can deadlock)
that imports torch and gmsfm-lite, about 3 s on a laptop CPU. A notebook that runs the
methods of section 1 and then an ablation pays that once, not once per cell: the pool
for a given number of workers lives until the interpreter exits. Every worker runs torch
on as many threads as its caller does when the pool starts (one by default: the processes are
the parallelism), and a caller that has changed its count since gets a pool of its own; the
callers start no more workers than the cores can run on that many threads (:func:`worker_processes`). Every
run is deterministic, so a result does not depend on which process made it (a float32 sum
over two threads rounds otherwise than over one, hence the caller's count).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from .errors import ConfigError, GmsfmError

#: The environment variable that sets torch's intra-op threads (unset or empty: 1).
TORCH_THREADS_ENV = "GMSFM_TORCH_THREADS"

_pools: dict[tuple[int, int], ProcessPoolExecutor] = {}  # by (workers, torch threads)
_loop_threads = 1  # map_in_threads' default; set by apply_thread_policy
_applied = False   # whether apply_thread_policy has run in this process


def check_count(value, name: str = "workers") -> None:
    """ConfigError unless ``value`` is an int >= 1 (a number of workers or threads)."""
    if not (isinstance(value, int) and value >= 1):
        raise ConfigError(f"{name} must be at least 1, got {value!r}")


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def torch_threads_from_env() -> int:
    """torch's intra-op threads as ``$GMSFM_TORCH_THREADS`` asks (unset or empty: 1); ConfigError if it is no count."""
    raw = os.environ.get(TORCH_THREADS_ENV, "").strip()
    if not raw:
        return 1
    if not (raw.isascii() and raw.isdigit()) or int(raw) < 1:
        raise ConfigError(f"{TORCH_THREADS_ENV}={raw!r}: must be a whole number of threads, at least 1 "
                          f"(unset it for the default, 1)")
    return int(raw)


def apply_thread_policy(torch_threads: int | None = None, loop_threads: int | None = None) -> dict[str, int]:
    """Set the thread counts this package runs with; returns them (the keys below).

    Args:
        torch_threads: torch's intra-op threads (``torch.set_num_threads``); default
            :func:`torch_threads_from_env`.
        loop_threads: :func:`map_in_threads`' default; default :func:`usable_cores`.

    OpenCV's own threads are set to 1. ``gmsfm_lite`` calls this once (:func:`ensure_thread_policy`);
    call it again to change the setting for the session (the tests do, to compare counts).
    """
    global _loop_threads, _applied
    import cv2
    import torch

    torch_threads = torch_threads_from_env() if torch_threads is None else torch_threads
    loop_threads = usable_cores() if loop_threads is None else loop_threads
    check_count(torch_threads, "torch_threads")
    check_count(loop_threads, "loop_threads")
    torch.set_num_threads(torch_threads)
    cv2.setNumThreads(1)
    _loop_threads = loop_threads
    _applied = True
    return thread_policy()


def ensure_thread_policy() -> None:
    """:func:`apply_thread_policy` with its defaults, unless it has run in this process already.

    A worker process sets its own counts first (its caller's torch threads, one loop thread), and a later
    import must keep them.
    """
    if not _applied:
        apply_thread_policy()


def thread_policy() -> dict[str, int]:
    """The thread counts in force: ``{"torch": ..., "loop": ..., "opencv": ...}``."""
    import cv2
    import torch

    return {"torch": torch.get_num_threads(), "loop": _loop_threads, "opencv": cv2.getNumThreads()}


def map_in_threads(fn, items, threads: int | None = None):
    """Yield ``fn(item)`` for each of ``items``, in order, computed on ``threads`` threads.

    ``threads`` defaults to the policy's loop threads (:func:`apply_thread_policy`: the cores
    this process may use; one in the worker processes below, so runs in workers do not
    oversubscribe).
    """
    threads = _loop_threads if threads is None else threads
    check_count(threads, "threads")
    items = list(items)
    if threads == 1 or len(items) < 2:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(min(threads, len(items))) as pool:
        yield from pool.map(fn, items)


def worker_processes(workers: int) -> int:
    """The worker processes to start when ``workers`` are asked: at most the usable cores over torch's threads.

    A worker runs torch on its caller's threads (:func:`worker_pool`), so two workers of two
    threads each on two cores would run four: torch's threads then wait on each other and a run
    takes many times as long (``docs/testing.md``). 1 means: run in this process, one call after
    another, which gives the same numbers.
    """
    import torch

    check_count(workers)
    return max(1, min(workers, usable_cores() // torch.get_num_threads()))


def _worker_start(torch_threads: int) -> None:
    """Worker start-up: the caller's torch threads and one loop thread per process; Ctrl-C is the parent's."""
    import signal
    import threading

    from tqdm import tqdm

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # else every idle worker prints a traceback
    # torch as the caller runs it: a run must give the same numbers in a worker as in the caller's process
    apply_thread_policy(torch_threads=torch_threads, loop_threads=1)
    # tqdm's default lock holds a named semaphore: a worker terminated on Ctrl-C would leak it, and the
    # resource tracker would warn about it at exit. A worker's bars need no lock shared between processes.
    tqdm.set_lock(threading.RLock())


def _pool_key(workers: int) -> tuple[int, int]:
    import torch

    return workers, torch.get_num_threads()


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """The session's pool of ``workers`` processes running torch on this process's threads now.

    Made on first use; a broken one is replaced. A caller that changes its torch threads
    (:func:`apply_thread_policy`) gets another pool, whose workers run that many.
    """
    if not (isinstance(workers, int) and workers >= 2):
        raise ConfigError(f"a worker pool needs at least 2 workers, got {workers!r}")
    key = _pool_key(workers)
    pool = _pools.get(key)
    if pool is None or getattr(pool, "_broken", False):
        pool = ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"), initializer=_worker_start,
                                   initargs=(key[1],))
        _pools[key] = pool
    return pool


def map_in_workers(fn, calls: list[tuple], workers: int) -> list:
    """``[fn(*args) for args in calls]``, the calls spread over :func:`worker_pool` (in the order given).

    ``fn`` and its arguments travel to the workers by pickle, so ``fn`` must be a
    module-level function. A worker that dies raises :class:`~gmsfm_lite.errors.GmsfmError`
    saying so, and the next call starts a fresh pool.
    """
    import signal

    key = _pool_key(workers)
    pool, futures = worker_pool(workers), []
    try:
        # Workers start during submit; with Ctrl-C blocked then, they inherit the block and a terminal's Ctrl-C
        # (sent to the whole process group) cannot interrupt their start-up: the parent's, delayed, handles it.
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT}) if hasattr(signal, "pthread_sigmask") else None
        try:
            futures = [pool.submit(fn, *args) for args in calls]
        finally:
            if mask is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        return [f.result() for f in futures]
    except BrokenProcessPool:
        _pools.pop(key, None)
        raise GmsfmError(
            "a worker process died before it finished: killed for memory, or started by a script whose "
            "top level does the work (spawned workers import the script again: put its work under "
            "`if __name__ == \"__main__\":`), or run with workers=1") from None
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):  # Ctrl-C or SIGTERM: stop the running calls too, not in minutes
            _pools.pop(key, None)
            # no future cancelled first: the pool's thread, finding its workers gone, sets an error on every
            # pending one, and on a cancelled one Python 3.11 raises there (a traceback on stderr)
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            pool.shutdown(wait=True)  # quick now; frees the queues (no "leaked semaphore")
        else:  # e.g. an error in a call: drop what has not started
            for f in futures:
                f.cancel()
        raise


@atexit.register
def _shut_down() -> None:
    for pool in _pools.values():
        pool.shutdown(wait=False, cancel_futures=True)
    _pools.clear()
