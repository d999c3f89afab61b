"""Worker processes: gm.run_methods and the session pool give the numbers of runs made one after another."""

from __future__ import annotations

import numpy as np
import pytest

import gmsfm_lite as gm
from gmsfm_lite import parallel
from gmsfm_lite.alignment import AlignmentConfig
from gmsfm_lite.bundle_adjustment import BAConfig
from gmsfm_lite.errors import ConfigError
from gmsfm_lite.mso import MSOConfig

SCENE = "orbit-small-outliers"
# short budgets: the point is that nothing changes with where a run is made
CONFIG = gm.PipelineConfig(alignment=AlignmentConfig(iterations=40), ba=BAConfig(iterations=40),
                           mso=MSOConfig(i_max=40, record_global_error=False))


def test_run_methods_in_workers_is_run_one_after_another():
    scene = gm.load_saved_scene(SCENE)
    methods = ("mast3r-sfm", "g-mast3r-sfm")
    here = {m: gm.run(scene, m, CONFIG) for m in methods}
    there = gm.run_methods(scene, methods, CONFIG, workers=2)
    assert list(there) == list(methods)
    for m in methods:
        assert there[m].metrics == here[m].metrics
        assert np.array_equal(there[m].reconstruction.cam_from_world, here[m].reconstruction.cam_from_world,
                              equal_nan=True)   # pruned views: NaN
    assert parallel.worker_pool(2) is parallel.worker_pool(2)   # started once, kept for the session
    with pytest.raises(ConfigError, match="unknown method"):
        gm.run_methods(scene, ["g-mast3r"], CONFIG, workers=2)
    with pytest.raises(ConfigError, match="workers must be at least 1"):
        gm.run_methods(scene, methods, CONFIG, workers=0)


def test_a_worker_that_dies_is_one_clear_error_and_the_next_call_gets_a_fresh_pool():
    import os

    with pytest.raises(gm.GmsfmError, match="a worker process died"):
        parallel.map_in_workers(os._exit, [(1,)], 2)
    assert parallel.map_in_workers(abs, [(-3,), (4,)], 2) == [3, 4]


def test_map_in_threads_keeps_the_order_and_says_what_is_wrong():
    import time

    def slow_first(i):
        time.sleep(0.05 if i == 0 else 0.0)  # the first item finishes last
        return i * i

    assert list(parallel.map_in_threads(slow_first, range(6), threads=3)) == [i * i for i in range(6)]
    assert list(parallel.map_in_threads(slow_first, range(3), threads=1)) == [0, 1, 4]
    with pytest.raises(ConfigError, match="threads must be at least 1"):
        list(parallel.map_in_threads(slow_first, range(3), threads=0))
    with pytest.raises(ZeroDivisionError):
        list(parallel.map_in_threads(lambda i: 1 / (i - 2), range(4), threads=2))


# ----------------------------------------------------------------------------- the thread policy

def _in_a_fresh_python(code: str, **env: str):
    """Run ``code`` in a new interpreter with ``env`` added; (exit code, stdout, stderr)."""
    import os
    import subprocess
    import sys

    environ = {k: v for k, v in os.environ.items() if k != parallel.TORCH_THREADS_ENV}
    done = subprocess.run([sys.executable, "-c", code], env={**environ, **env}, capture_output=True, text=True,
                          timeout=300)
    return done.returncode, done.stdout.strip(), done.stderr.strip()


def test_importing_the_package_applies_the_thread_policy():
    # torch and OpenCV set to 3 first, on any machine, so the 1s after the import are the policy's
    code = ("import os, cv2, torch; torch.set_num_threads(3); cv2.setNumThreads(3); "
            "before = torch.get_num_threads(), cv2.getNumThreads(); import gmsfm_lite.pipeline; "
            "from gmsfm_lite import parallel; "
            "print(*before, torch.get_num_threads(), cv2.getNumThreads(), parallel.thread_policy()['loop'], "
            "len(os.sched_getaffinity(0)))")
    rc, out, err = _in_a_fresh_python(code)
    assert rc == 0, err
    torch_before, opencv_before, torch_threads, opencv, loop, cores = map(int, out.split())
    assert (torch_before, opencv_before, torch_threads, opencv) == (3, 3, 1, 1)
    assert loop == cores   # the loops' own count: the cores this process may use
    rc, out, err = _in_a_fresh_python(code, **{parallel.TORCH_THREADS_ENV: "2"})
    assert rc == 0, err
    assert out.split()[2:4] == ["2", "1"]   # the override, for running the suite on two torch threads


@pytest.mark.parametrize("value", ["two", "0", "-1", "1.5", "²"])
def test_a_bad_torch_threads_variable_is_one_clear_error(monkeypatch, value):
    monkeypatch.setenv(parallel.TORCH_THREADS_ENV, value)
    with pytest.raises(ConfigError, match=rf"^GMSFM_TORCH_THREADS='{value}': must be a whole number of threads, "
                                          r"at least 1 \(unset it for the default, 1\)$"):
        parallel.torch_threads_from_env()
    for blank in ("", " "):
        monkeypatch.setenv(parallel.TORCH_THREADS_ENV, blank)
        assert parallel.torch_threads_from_env() == 1


def test_a_bad_torch_threads_variable_stops_the_import_and_the_command_line_with_that_message():
    message = "GMSFM_TORCH_THREADS='lots': must be a whole number of threads, at least 1 (unset it for the default, 1)"
    rc, out, err = _in_a_fresh_python("import gmsfm_lite.scene", **{parallel.TORCH_THREADS_ENV: "lots"})
    assert rc != 0 and err.splitlines()[-1] == f"gmsfm_lite.errors.ConfigError: {message}"
    rc, out, err = _in_a_fresh_python("import sys; from gmsfm_lite.cli import main; sys.exit(main(['demo']))",
                                      **{parallel.TORCH_THREADS_ENV: "lots"})
    assert (rc, out, err) == (2, "", f"gmsfm-lite: error: {message}")   # before any work, one line


def test_apply_thread_policy_sets_what_it_returns_and_checks_its_counts():
    import threading

    import torch

    def threads_used() -> set[int]:
        return set(parallel.map_in_threads(lambda i: threading.get_ident(), range(12)))

    before = parallel.thread_policy()
    try:
        assert parallel.apply_thread_policy(torch_threads=2, loop_threads=3) == {"torch": 2, "loop": 3, "opencv": 1}
        assert torch.get_num_threads() == 2
        used = threads_used()   # the loop count is map_in_threads' default: a pool of at most 3
        assert threading.get_ident() not in used and 1 <= len(used) <= 3
        parallel.apply_thread_policy(torch_threads=1, loop_threads=1)
        assert torch.get_num_threads() == 1
        assert threads_used() == {threading.get_ident()}   # one loop thread: the caller's own
        with pytest.raises(ConfigError, match="torch_threads must be at least 1, got 0"):
            parallel.apply_thread_policy(torch_threads=0)
        with pytest.raises(ConfigError, match="loop_threads must be at least 1, got 2.0"):
            parallel.apply_thread_policy(loop_threads=2.0)
    finally:
        parallel.apply_thread_policy(torch_threads=before["torch"], loop_threads=before["loop"])


def test_workers_run_their_callers_torch_threads_and_one_loop_thread(monkeypatch):
    # a run must give the same numbers in a worker as in its caller (tests/test_ablation.py), so a worker runs torch
    # on the caller's threads, loops on 1; a caller that changes its count gets a pool of its own
    monkeypatch.setenv(parallel.TORCH_THREADS_ENV, "2")
    before = parallel.thread_policy()
    # each call first imports a module that computes (which applies the policy where none was set)
    asked = "__import__('gmsfm_lite.pipeline') and __import__('gmsfm_lite.parallel').parallel.thread_policy()"
    for key in [(2, 2), (2, 1)]:   # fresh pools, started where the variable is set
        if key in parallel._pools:
            parallel._pools.pop(key).shutdown(wait=True)
    made = []
    try:
        for threads in (2, 1):
            parallel.apply_thread_policy(torch_threads=threads)
            made.append(parallel.worker_pool(2))
            policies = parallel.map_in_workers(eval, [(asked,), (asked,)], 2)
            assert policies == [{"torch": threads, "loop": 1, "opencv": 1}] * 2
        assert made[0] is not made[1]
        assert parallel.map_in_workers(parallel.torch_threads_from_env, [()], 2) == [2]   # the variable reached them
    finally:
        parallel.apply_thread_policy(torch_threads=before["torch"], loop_threads=before["loop"])
        for key in [k for k, pool in parallel._pools.items() if any(pool is m for m in made)]:
            parallel._pools.pop(key).shutdown(wait=True)   # no pool of this test's outlives it


def test_worker_processes_never_ask_for_more_threads_than_cores(monkeypatch):
    # two workers of two torch threads on two cores would run four threads: torch's threads wait on each other
    # and notebook 06's ablation took over 20 minutes instead of about one; such a call runs in this process
    before = parallel.thread_policy()
    monkeypatch.setattr(parallel, "usable_cores", lambda: 2)
    try:
        parallel.apply_thread_policy(torch_threads=1)
        assert [parallel.worker_processes(w) for w in (1, 2, 3)] == [1, 2, 2]
        parallel.apply_thread_policy(torch_threads=2)
        assert [parallel.worker_processes(w) for w in (1, 2, 3)] == [1, 1, 1]
        monkeypatch.setattr(parallel, "usable_cores", lambda: 8)
        assert parallel.worker_processes(3) == 3 and parallel.worker_processes(6) == 4
        with pytest.raises(ConfigError, match="workers must be at least 1"):
            parallel.worker_processes(0)
    finally:
        parallel.apply_thread_policy(torch_threads=before["torch"], loop_threads=before["loop"])
