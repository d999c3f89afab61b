"""The package's exception hierarchy.

Every error the library raises on purpose derives from :class:`GmsfmError`, so a
caller can catch one type. Each names what is wrong in its message.
"""

from __future__ import annotations


class GmsfmError(Exception):
    """Base class of all errors raised by gmsfm-lite."""


class SceneFormatError(GmsfmError, ValueError):
    """A scene file (or in-memory scene) breaks a rule of the scene format.

    ``key`` is the scene key at fault (``None`` for file-level problems such as a
    truncated archive), ``problem`` says what is wrong with it.
    """

    def __init__(self, key: str | None, problem: str):
        self.key = key
        self.problem = problem
        where = f"scene key '{key}'" if key is not None else "scene file"
        super().__init__(f"{where}: {problem}")


class ConfigError(GmsfmError, ValueError):
    """A parameter is out of its valid range or names an unknown option."""


class ReconstructionError(GmsfmError, RuntimeError):
    """The pipeline cannot produce a reconstruction (e.g. every view was pruned)."""


class OutputExistsError(GmsfmError, FileExistsError):
    """An output directory exists, is not empty, and overwriting was not allowed."""


class DatasetError(GmsfmError, ValueError):
    """A dataset on disk (COLMAP, ETH3D, Middlebury layout) is missing or malformed."""
