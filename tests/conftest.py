import os
from pathlib import Path

import numpy as np
import pytest

from gmsfm_lite.parallel import ensure_thread_policy

# The package's thread policy (one torch thread unless GMSFM_TORCH_THREADS says otherwise), in force before any
# test, as the package's first computing import applies it for every other caller (gmsfm_lite/__init__.py).
ensure_thread_policy()

# The complete notebooks' exercise checks raise on a wrong answer here (gmsfm_lite.exercises.check): nbval passes any
# cell that does not raise, and a solution that no longer passes its check must fail the suite. Kernels inherit it.
os.environ["GMSFM_STRICT_CHECKS"] = "1"

REPO = Path(__file__).resolve().parent.parent

# xdist (`--dist loadfile`) hands out whole files, the next one to whichever worker runs dry, in the order they are
# collected (`--no-loadscope-reorder`, pytest-xdist 3.8; since 3.5 it would sort them by their number of tests). A
# long file handed out late runs alone at the end while the other core idles, so the longest go first (longest
# processing time first). Seconds per file from `--durations=0` on a 2-core machine, 2026-12-25 (1,643 s in all);
# only the order matters, and a file not listed keeps its place after these.
LONGEST_FIRST = {
    "tests/test_browser.py": 357, "tests/test_exercises.py": 202, "tests/test_folds.py": 145,
    "tests/test_compare.py": 118, "notebooks/04_graph_based_view_pruning.ipynb": 71, "tests/test_cli_process.py": 66,
    "tests/test_student_edition.py": 60, "tests/test_classroom.py": 53, "tests/test_mso.py": 51,
    "notebooks/07_real_images.ipynb": 50, "tests/test_levenberg_marquardt.py": 48, "tests/test_parallel.py": 39,
    "tests/test_pairing.py": 38, "notebooks/05_multi_stage_optimization.ipynb": 37,
}


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -LONGEST_FIRST.get(item.nodeid.split("::")[0], 0))  # stable: files stay whole


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real scenes (templeRing, lund_door), found through $GMSFM_DATA; skip without them."""
    root = os.environ.get("GMSFM_DATA")
    if not root or not Path(root).is_dir():
        pytest.skip("real-image data not available: set GMSFM_DATA to the folder holding middlebury/ and colmap/")
    return Path(root)


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
