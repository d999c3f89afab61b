"""The suite's own hand-out order (tests/conftest.py, docs/testing.md 'Which worker runs what')."""

from __future__ import annotations

import shlex
import tomllib
from types import SimpleNamespace

from conftest import LONGEST_FIRST, REPO, pytest_collection_modifyitems


def test_every_file_listed_longest_first_exists():
    # a renamed file would silently drop back into the collection order
    missing = [path for path in LONGEST_FIRST if not (REPO / path).is_file()]
    assert not missing, missing


def test_xdist_keeps_the_order_it_is_given():
    options = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    args = shlex.split(options["addopts"])
    assert "--no-loadscope-reorder" in args  # else xdist sorts files by their number of tests
    assert args[args.index("--dist") + 1] == "loadfile"


def test_longest_files_go_first_and_every_file_stays_whole_and_in_order():
    slow, slower = sorted(LONGEST_FIRST, key=LONGEST_FIRST.get)[:2]
    nodeids = ["tests/test_a.py::one", f"{slow}::one", "tests/test_a.py::two", f"{slower}::one", "tests/test_b.py::one",
               f"{slow}::two"]
    items = [SimpleNamespace(nodeid=nodeid) for nodeid in nodeids]
    pytest_collection_modifyitems(None, items)
    assert [item.nodeid for item in items] == [f"{slower}::one", f"{slow}::one", f"{slow}::two", "tests/test_a.py::one",
                                               "tests/test_a.py::two", "tests/test_b.py::one"]
