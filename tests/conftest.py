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


# ----------------------------------------------------------------------------- the browser test runs alone
# With pytest-xdist (pyproject's addopts) the test files run on every core at once. tests/test_browser.py
# times redraws in a real browser, so while it runs it has the machine to itself: every other test item
# (nbval's cells included) holds a shared lock, the browser test an exclusive one. A gate lock taken first
# lets the exclusive lock in as soon as the running items end, instead of waiting for a pause.
_LOCKS: tuple | None = None


def _locks():
    global _LOCKS
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if _LOCKS is None and run and int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        import tempfile

        base = Path(tempfile.gettempdir()) / f"gmsfm-lite-tests-{run}"
        _LOCKS = (open(f"{base}.gate", "a+"), open(f"{base}.lock", "a+"))
    return _LOCKS


def pytest_configure(config):
    config.addinivalue_line("markers", "exclusive: runs with no other test item running at the same time")


def pytest_unconfigure(config):
    global _LOCKS
    for handle in _LOCKS or ():
        handle.close()
    _LOCKS = None


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    import fcntl

    locks = _locks()
    if locks is None:
        yield
        return
    gate, lock = locks
    exclusive = item.get_closest_marker("exclusive") is not None
    if exclusive:
        if not getattr(item.session, "_gmsfm_exclusive", False):  # the first of the module's items
            fcntl.flock(gate, fcntl.LOCK_EX)
            fcntl.flock(lock, fcntl.LOCK_EX)
            item.session._gmsfm_exclusive = True
        try:
            yield
        finally:
            if nextitem is None or nextitem.get_closest_marker("exclusive") is None:
                fcntl.flock(lock, fcntl.LOCK_UN)
                fcntl.flock(gate, fcntl.LOCK_UN)
                item.session._gmsfm_exclusive = False
        return
    fcntl.flock(gate, fcntl.LOCK_SH)
    fcntl.flock(lock, fcntl.LOCK_SH)
    fcntl.flock(gate, fcntl.LOCK_UN)
    try:
        yield
    finally:
        fcntl.flock(lock, fcntl.LOCK_UN)
