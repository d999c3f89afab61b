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
