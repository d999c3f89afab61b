import os
from pathlib import Path

import numpy as np
import pytest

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
