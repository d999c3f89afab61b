"""Argument checking for the command line: every option is refused before any work starts.

``number`` builds the argparse ``type=`` of every numeric option (finite, in its
documented range); ``device`` checks a torch device string; ``Parser`` prints
argparse's complaints as one ``gmsfm-lite: error: argument --flag: ...`` line.
argparse names the flag itself when a ``type=`` raises ArgumentTypeError.
``warnings_to_stderr`` shows the package's warnings as ``gmsfm-lite: warning: ...``
lines and collects them for ``report.json``. ``printable`` makes a user's string
(a file name, a view name, a path) safe to print; ``stderr_line`` and ``say`` apply it
to every line they print. ``stop_signals`` turns SIGTERM into :class:`Terminated`.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
import unicodedata
import warnings
from contextlib import contextmanager
from typing import Callable, Iterator

from .errors import GmsfmWarning


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line and exit code 2 (sub-command parsers inherit it)."""

    def error(self, message: str):
        self.exit(2, f"gmsfm-lite: error: {message} (see {self.prog} --help)\n")


def number(kind: type = float, low: float | None = None, high: float | None = None, *,
           low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: a finite ``kind`` (int or float) in ``[low, high]`` (``(low, high]`` if ``low_open``)."""
    what = "an integer" if kind is int else "a finite number"
    if low is not None and high is not None:
        want = f"{what} in {'(' if low_open else '['}{low:g}, {high:g}]"
    elif low is not None:
        want = f"{what} {'>' if low_open else '>='} {low:g}"
    else:
        want = what if high is None else f"{what} <= {high:g}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        too_low = low is not None and (value <= low if low_open else value < low)
        if not math.isfinite(value) or too_low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text}")
        return value

    return parse


def device(text: str) -> str:
    """An argparse ``type=`` for ``--device``: a torch device this machine has (cpu, cuda, cuda:N)."""
    from .errors import ConfigError
    from .optim import resolve_device

    try:
        resolve_device(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


#: ``frontends.classical.CAMERA_MODES``, spelt out so that building the parser imports no torch
CAMERA_MODES = ("auto", "single", "per-image")


def add_camera_mode(p, help_text: str) -> None:
    """The ``--camera-mode`` option of ``predict`` and ``compare``: which views share one focal."""
    p.add_argument("--camera-mode", choices=CAMERA_MODES, default="auto", help=help_text)


def pair_graph(text: str) -> str:
    """An argparse ``type=`` for ``--pairs``: a pair graph :mod:`gmsfm_lite.pairing` knows."""
    from .errors import ConfigError
    from .pairing import parse_pair_graph

    try:
        return str(parse_pair_graph(text))
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_pairs(p, help_text: str) -> None:
    """The ``--pairs`` option of ``predict``, ``compare`` and ``synth``: the pair graph matched."""
    p.add_argument("--pairs", type=pair_graph, metavar="GRAPH", help=help_text)


def printable(text) -> str:
    """``str(text)`` with every character a terminal would act on written as an escape.

    Control characters but the tab (NUL, ESC, DEL, the C1 range), format characters (the
    right-to-left override and the like) and lone surrogates become ``\\xNN`` /
    ``\\uNNNN``. A surrogate that stands for an undecodable byte of a file name
    (Python's ``surrogateescape``: U+DC80-U+DCFF) is written as that byte, ``\\xff``.
    The result can be printed on any terminal and in any encoding that holds the rest.
    """
    out = []
    for ch in str(text):
        code = ord(ch)
        if 0xDC80 <= code <= 0xDCFF:  # a byte of a name that is not UTF-8
            out.append(f"\\x{code - 0xDC00:02x}")
        elif ch != "\t" and unicodedata.category(ch) in ("Cc", "Cf", "Cs"):
            out.append(f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}")
        else:
            out.append(ch)
    return "".join(out)


def stderr_line(kind: str, text: str) -> None:
    """Print ``gmsfm-lite: KIND: TEXT`` on stderr, as one line (white space joined, see :func:`printable`)."""
    print(f"gmsfm-lite: {kind}: {printable(' '.join(str(text).split()))}", file=sys.stderr)


def say(text="") -> None:
    """Print ``text`` on stdout, each line through :func:`printable` (names in it come from the user)."""
    print("\n".join(printable(line) for line in str(text).split("\n")))


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived: stop as for Ctrl-C (every ``except KeyboardInterrupt`` cleans up), exit 143."""


def _raise_terminated(signum, frame):
    raise Terminated()


@contextmanager
def stop_signals() -> Iterator[None]:
    """Within the block, SIGTERM raises :class:`Terminated` (the main thread only; the old handler comes back).

    A process started with SIGTERM ignored keeps ignoring it.
    """
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGTERM) == signal.SIG_IGN:
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def warnings_to_stderr() -> Iterator[list[str]]:
    """Print each GmsfmWarning once as a ``gmsfm-lite: warning: ...`` line; yield the list of them (for report.json).

    Nested blocks are fine: the innermost one prints and collects.
    """
    notes: list[str] = []
    with warnings.catch_warnings():
        warnings.simplefilter("always", GmsfmWarning)  # de-duplicated by text below, not by code line
        show = warnings.showwarning

        def show_gmsfm(message, category, filename, lineno, file=None, line=None):
            if not issubclass(category, GmsfmWarning):
                return show(message, category, filename, lineno, file, line)
            if str(message) not in notes:
                notes.append(str(message))
                stderr_line("warning", message)

        warnings.showwarning = show_gmsfm
        yield notes
