"""Hostile input at the level of processes and paths (issue 25): names, signals, races, output paths.

Real ``gmsfm-lite`` processes where the operating system is the point (undecodable
file names, Ctrl-C, SIGTERM, two runs at once), ``gmsfm_lite.cli.main(argv)``
elsewhere. Scenes are 6-view synthetic orbits, images crops of a random texture.
Waits are generous (a loaded 2-core machine starts a process in about 10 s); what
each test measures is stated in its assertion.
"""

import json
import os
import signal
import subprocess
import sys
import time
import unicodedata
from pathlib import Path

import cv2
import numpy as np
import pytest

import gmsfm_lite.pipeline
from gmsfm_lite.cli import main
from gmsfm_lite.export import MARKER
from gmsfm_lite.scene import read_scene, write_scene
from gmsfm_lite.synthetic import preset, synthesize

FAST = ["--ga-iterations", "20", "--ba-iterations", "20", "--quiet"]
SLOW = ["--ga-iterations", "1000000", "--quiet"]  # minutes: the run is still going when the test acts
EXE = Path(sys.executable).with_name("gmsfm-lite")
CMD = [str(EXE)] if EXE.is_file() else [sys.executable, "-m", "gmsfm_lite.cli"]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "scene.npz"
    write_scene(synthesize(preset("orbit-small", n_views=6), 0)[0], path)
    return path


def texture_crops(folder: bytes, names: list[bytes]) -> None:
    """Overlapping 320 x 240 crops of one random texture, written under the byte names ``names`` in ``folder``."""
    rng = np.random.default_rng(0)
    small = rng.uniform(0, 255, (80, 120)).astype(np.float32)
    texture = np.clip(cv2.resize(small, (600, 400), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    os.makedirs(folder, exist_ok=True)
    for k, name in enumerate(names):
        ok, png = cv2.imencode(".png", texture[40 + 10 * k: 280 + 10 * k, 60 * k: 320 + 60 * k])
        with open(os.path.join(folder, name), "wb") as fh:
            fh.write(png.tobytes())


def start(argv: list[str], cwd: Path, env: dict | None = None, **kwargs) -> subprocess.Popen:
    # SIG_DFL: a child of a shell's background job inherits SIGINT ignored, and Python keeps it ignored
    return subprocess.Popen(CMD + argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, **(env or {})},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kwargs)


def lines_of(err: bytes) -> list[str]:
    return [line for line in err.decode("utf-8", "backslashreplace").splitlines() if line.strip()]


def control_characters(text: str) -> list[str]:
    """Characters a terminal acts on (other than the line break), and lone surrogates."""
    return [repr(c) for c in text if c != "\n" and unicodedata.category(c) in ("Cc", "Cf", "Cs")]


def dead_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


# ----------------------------------------------------------------------------- 1. names that are not UTF-8


# LC_ALL=C without Python's UTF-8 rescue (PEP 538/540 turned off): every non-ASCII byte of a name is undecodable
C_LOCALE = {"LC_ALL": "C", "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"}


@pytest.mark.parametrize("name,env", [(b"\xff.png", {}), ("vue-\u00e9t\u00e9.png".encode(), C_LOCALE)],
                         ids=["not-utf8", "non-ascii-under-LC_ALL=C"])
def test_file_name_that_is_not_utf8_is_read_and_printed_safely(tmp_path, name, env):
    """Before: OpenCV got the name with lone surrogates and the process died of SIGSEGV (exit 139), silently."""
    texture_crops(os.fsencode(tmp_path / "imgs"), [b"v0.png", name, b"v2.png"])
    proc = start(["predict", "imgs", "--out", "s.npz", "--max-side", "320", "--max-keypoints", "300", "--quiet"],
                 tmp_path, env)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, (proc.returncode, err)
    assert b"Traceback" not in err
    scene = read_scene(tmp_path / "s.npz")
    assert sorted(os.fsencode(n) for n in scene.view_names.tolist()) == sorted([b"v0.png", name, b"v2.png"])
    assert control_characters((out + err).decode("ascii" if env else "utf-8")) == []  # strict: no raw byte printed


def test_undecodable_view_name_reaches_the_colmap_model_as_the_file_bytes(tmp_path):
    """``run`` of such a scene: the model names the image by the file's bytes (before: UnicodeEncodeError at the
    end, exit 1, the computation lost)."""
    texture_crops(os.fsencode(tmp_path / "imgs"), [b"v0.png", b"\xff.png", b"v2.png"])
    assert main(["predict", str(tmp_path / "imgs"), "--out", str(tmp_path / "s.npz"), "--max-side", "320",
                 "--max-keypoints", "300", "--quiet"]) == 0
    assert main(["run", str(tmp_path / "s.npz"), "--method", "mast3r-sfm", "--out", str(tmp_path / "o")] + FAST) == 0
    model = (tmp_path / "o" / "colmap" / "images.txt").read_bytes()
    assert b" \xff.png\n" in model
    assert json.loads((tmp_path / "o" / "report.json").read_text())


# ----------------------------------------------------------------------------- 2. two runs, one output folder


def test_second_run_to_the_same_new_folder_stops_at_once(scene_file, tmp_path):
    """Both started together: one claims ``o`` and works; the other exits 2 in one line while the first still runs
    (before: both ran, and the later one silently replaced the other's result)."""
    procs = [start(["run", str(scene_file), "--out", "o"] + SLOW, tmp_path) for _ in range(2)]
    t0, finished = time.monotonic(), []
    while not finished and time.monotonic() - t0 < 180:
        finished = [p for p in procs if p.poll() is not None]
        time.sleep(0.2)
    for p in procs:
        if p not in finished:
            p.send_signal(signal.SIGINT)
    results = [(p.returncode if p in finished else p.wait(timeout=60), p.communicate()[1]) for p in procs]
    assert len(finished) == 1, f"after {time.monotonic() - t0:.0f} s: {results}"
    code, err = results[procs.index(finished[0])]
    lines = lines_of(err)
    assert code == 2 and len(lines) == 1 and "being written by another gmsfm-lite run" in lines[0], results
    other = results[1 - procs.index(finished[0])]
    assert other[0] == 130, other
    assert os.listdir(tmp_path) == []  # the interrupted winner left nothing, its lock included


def test_a_later_run_removes_what_dead_runs_left(scene_file, tmp_path, capsys):
    """``.o.tmp-PID`` of a process that no longer exists goes; one of a live process and a folder that is not
    gmsfm-lite's stay (before: nothing ever removed them)."""
    dead, alive, dead_too = dead_pid(), os.getppid(), dead_pid()  # alive: pytest's parent (main() runs as pytest)
    stale, live, foreign = (tmp_path / f".o.tmp-{dead}", tmp_path / f".o.tmp-{alive}", tmp_path / f".o.tmp-{dead_too}")
    for folder in (stale, live, foreign):
        folder.mkdir()
    (stale / MARKER).write_text("x")
    (foreign / "mine.txt").write_text("the user's")
    assert main(["run", str(scene_file), "--method", "mast3r-sfm", "--out", str(tmp_path / "o")] + FAST) == 0
    assert not stale.exists() and live.exists() and (foreign / "mine.txt").exists()
    assert (tmp_path / "o" / "report.json").is_file()


# ----------------------------------------------------------------------------- 3. Ctrl-C and SIGTERM


def torch_loading(pid: int) -> bool:
    """Whether the process has begun to load torch's libraries (the seconds-long import is under way)."""
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("when", ["torch-loading", 1.0, 2.5])
def test_ctrl_c_in_the_first_seconds_is_one_line(scene_file, tmp_path, when):
    """Before: 12-34 lines of KeyboardInterrupt traceback (torch loading before main()'s handler).

    "torch-loading": the moment the process maps torch's first library, found through
    /proc (a fixed 0.3 s lands in Python's own start-up on a loaded machine, whose
    KeyboardInterrupt no program can catch).
    """
    proc = start(["run", str(scene_file), "--out", "o"] + SLOW, tmp_path)
    if when == "torch-loading":
        if not Path(f"/proc/{proc.pid}/maps").exists():
            proc.kill()
            pytest.skip("needs /proc to see torch loading")
        t0 = time.monotonic()
        while not torch_loading(proc.pid) and proc.poll() is None and time.monotonic() - t0 < 120:
            time.sleep(0.01)
        assert torch_loading(proc.pid), proc.communicate()
    else:
        time.sleep(when)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    lines = lines_of(err)
    assert proc.returncode == 130 and len(lines) == 1, (proc.returncode, err)
    assert lines[0] == "gmsfm-lite: error: interrupted (Ctrl-C); no half-written output was left", err
    assert os.listdir(tmp_path) == []


def test_sigterm_mid_run_is_one_line_exit_143(scene_file, tmp_path):
    """Before: killed by the signal (exit -15), nothing said."""
    proc = start(["run", str(scene_file), "--out", "o"] + SLOW, tmp_path)
    time.sleep(6)  # into the start-up or the optimisation: both must end the same way
    assert proc.poll() is None, proc.communicate()
    t0 = time.monotonic()
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    lines = lines_of(err)
    assert proc.returncode == 143 and len(lines) == 1 and lines[0].startswith("gmsfm-lite: error: terminated"), err
    assert time.monotonic() - t0 < 30 and os.listdir(tmp_path) == []


SIGTERM_WHILE_WRITING = """
import os, signal, sys, time
import gmsfm_lite.export
def write_ply(*args, **kwargs):  # the model is written, the temporary folder full: now SIGTERM
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(30)
gmsfm_lite.export.write_ply = write_ply
from gmsfm_lite.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_sigterm_while_writing_leaves_no_temporary_folder(scene_file, tmp_path):
    """Before: exit -15 and ``.o.tmp-PID`` left beside the output for good."""
    proc = subprocess.Popen([sys.executable, "-c", SIGTERM_WHILE_WRITING, "run", str(scene_file), "--method",
                             "mast3r-sfm", "--out", "o"] + FAST, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 143 and len(lines_of(err)) == 1, (proc.returncode, err)
    assert os.listdir(tmp_path) == []


def children_of(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc to find the worker processes")
@pytest.mark.parametrize("wait", [0.5, 20.0], ids=["workers-starting", "workers-running"])
def test_ctrl_c_during_ablation_with_workers_is_one_line_and_prompt(tmp_path, wait):
    """Ctrl-C at a terminal reaches the whole process group, workers included. Before: 72-94 lines of worker
    tracebacks, or an exit only after the workers' runs ended (80-90 s)."""
    proc = start(["ablation", "--quick", "--workers", "2", "--out", "a", "--quiet"], tmp_path,
                 start_new_session=True)
    t0 = time.monotonic()
    while len(children_of(proc.pid)) < 2 and proc.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    workers = children_of(proc.pid)
    assert len(workers) >= 2, proc.communicate()
    time.sleep(wait)
    assert proc.poll() is None, proc.communicate()
    t1 = time.monotonic()
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    seconds = time.monotonic() - t1
    lines = lines_of(err)
    assert proc.returncode == 130 and len(lines) <= 2 and lines[0].startswith("gmsfm-lite: error: interrupted"), err
    assert seconds < 20, f"exited {seconds:.0f} s after Ctrl-C"
    time.sleep(1)
    assert [w for w in workers if Path(f"/proc/{w}").exists() and "zombie" not in
            Path(f"/proc/{w}/status").read_text()] == []
    assert os.listdir(tmp_path) == []


# ----------------------------------------------------------------------------- 4. found before the work


@pytest.fixture
def no_work(monkeypatch):
    """The computation must not start: ``pipeline.run`` fails the test if it is called."""
    def run(*args, **kwargs):
        raise AssertionError("the computation started")

    monkeypatch.setattr(gmsfm_lite.pipeline, "run", run)


def one_error_line(capsys, *words) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gmsfm-lite: error:"), err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


def test_dangling_link_as_out_is_refused_before_any_work(scene_file, tmp_path, capsys, no_work):
    os.symlink(tmp_path / "gone", tmp_path / "o")
    assert main(["run", str(scene_file), "--out", str(tmp_path / "o")] + FAST) == 2
    one_error_line(capsys, "broken symbolic link")
    assert sorted(os.listdir(tmp_path)) == ["o"] and os.path.islink(tmp_path / "o")


def test_link_to_a_folder_as_out_writes_into_that_folder(scene_file, tmp_path):
    (tmp_path / "real").mkdir()
    os.symlink(tmp_path / "real", tmp_path / "o")
    assert main(["run", str(scene_file), "--method", "mast3r-sfm", "--out", str(tmp_path / "o")] + FAST) == 0
    assert os.path.islink(tmp_path / "o") and (tmp_path / "real" / "report.json").is_file()
    assert sorted(os.listdir(tmp_path)) == ["o", "real"]


@pytest.mark.parametrize("command", ["run", "synth"])
def test_over_long_out_name_is_refused_before_any_work(scene_file, tmp_path, capsys, no_work, command):
    """A name that fits NAME_MAX, but not once ``.NAME.tmp-PID`` is made of it. Before: refused only after
    the computation (the temporary folder could not be made)."""
    limit = os.pathconf(tmp_path, "PC_NAME_MAX")
    name = "o" * (limit - 4) + (".npz" if command == "synth" else "")
    argv = (["synth", "--preset", "orbit-small"] if command == "synth" else ["run", str(scene_file)] + FAST)
    assert main(argv + ["--out", str(tmp_path / name)]) == 2
    one_error_line(capsys, "too long", str(limit))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("bad", ["bad\ud800name", "nul\x00byte"], ids=["lone-surrogate", "nul"])
def test_view_name_that_cannot_be_written_is_refused_before_any_work(scene_file, tmp_path, capsys, no_work, bad):
    scene = read_scene(scene_file)
    names = scene.view_names.tolist()
    names[2] = bad
    write_scene(scene.replace(view_names=np.array(names)), tmp_path / "s.npz")
    assert main(["run", str(tmp_path / "s.npz"), "--out", str(tmp_path / "o")] + FAST) == 2
    line = one_error_line(capsys, "view_names", "view 2")
    assert control_characters(line) == []
    assert sorted(os.listdir(tmp_path)) == ["s.npz"]


# ----------------------------------------------------------------------------- 5. names printed safely


def test_escape_sequences_and_nul_in_names_never_reach_the_terminal(scene_file, tmp_path, capsys):
    """Error lines quote user-supplied names; before, ESC, BEL, NUL and a right-to-left override went out raw."""
    nasty = "\x1b]0;pwned\x07\x1b[2J\u202e"
    folder = tmp_path / f"imgs{nasty}"
    texture_crops(os.fsencode(folder), [b"v0.png", b"v1.png"])
    (folder / f"v2{nasty}.png").write_bytes(b"not an image at all")
    assert main(["predict", str(folder), "--out", str(tmp_path / "s.npz"), "--quiet"]) == 2
    assert main(["run", str(scene_file), "--out", f"{tmp_path}/nul\x00{nasty}/o"] + FAST) == 2
    (tmp_path / f"file{nasty}").write_text("x")
    assert main(["run", str(scene_file), "--out", str(tmp_path / f"file{nasty}" / "o")] + FAST) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 3 and all(line.startswith("gmsfm-lite: error:") for line in lines), captured.err
    assert control_characters(captured.err + captured.out) == []
    assert "\\x1b]0;pwned\\x07" in lines[0] and "\\x00" in lines[1]  # shown escaped, still readable
