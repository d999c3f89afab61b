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
