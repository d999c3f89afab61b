"""The package's exception and warning hierarchy.

Every error the library raises on purpose derives from :class:`GmsfmError`, so a
caller can catch one type. Each names what is wrong in its message. Data problems
that are not fatal (a truncated image, a view left unregistered) are issued as
:class:`GmsfmWarning` through :mod:`warnings`; the command line prints them as
``gmsfm-lite: warning: ...`` lines and puts them into ``report.json``.
"""

from __future__ import annotations


class GmsfmError(Exception):
    """Base class of all errors raised by gmsfm-lite."""


class SceneFormatError(GmsfmError, ValueError):
    """A scene file (or in-memory scene) breaks a rule of the scene format.

    ``key`` is the scene key at fault (``None`` for file-level problems such as a
    truncated archive), ``problem`` says what is wrong with it, ``path`` is the
    file (``None`` for a scene built in memory).
    """

    def __init__(self, key: str | None, problem: str, path=None):
        self.key = key
        self.problem = problem
        self.path = path
        where = f"scene key '{key}'" if key is not None else "scene file"
        super().__init__(f"{path}: {where}: {problem}" if path is not None else f"{where}: {problem}")


class ConfigError(GmsfmError, ValueError):
    """A parameter is out of its valid range or names an unknown option."""


class ReconstructionError(GmsfmError, RuntimeError):
    """The pipeline cannot produce a reconstruction (e.g. every view was pruned)."""


class OutputPathError(GmsfmError):
    """An output path cannot or must not be written: its parent is a file or not writable,
    or writing it would replace something that is not gmsfm-lite's own output."""


class OutputExistsError(OutputPathError, FileExistsError):
    """An output exists (a file, or a folder that is not empty) and overwriting was not allowed."""


class DatasetError(GmsfmError, ValueError):
    """A dataset on disk (COLMAP, ETH3D, Middlebury layout) is missing or malformed."""


class ClassroomError(GmsfmError, ValueError):
    """A classroom input is unusable (``gmsfm_lite.classroom``): a source or submissions folder, a
    notebook, an autograder folder, or an exercise cell that breaks the conventions of docs/classroom.md."""


class GmsfmWarning(UserWarning):
    """A data problem the pipeline works around (it names the file, view or pair)."""
