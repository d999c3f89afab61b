import os
from pathlib import Path

import numpy as np
import pytest
import torch

# One intra-op thread, as every notebook sets: the tests' problems are small, and with two threads
# torch waits on a thread the OS has parked whenever another process holds a core (tests/test_ablation.py:
# 96 s with two threads against 12 s with one while a second job ran; docs/benchmarks.md).
torch.set_num_threads(1)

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
