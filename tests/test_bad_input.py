"""Bad input through the command line (issue 15): one line, exit 2, nothing half-written, files kept.

Every test goes through ``gmsfm_lite.cli.main(argv)`` or a real ``gmsfm-lite``
process. Scenes are 6-view synthetic orbits and runs take a few dozen iterations,
so the file stays fast; images are crops of a random texture (no real data).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from gmsfm_lite.cli import build_parser, main
from gmsfm_lite.export import MARKER
from gmsfm_lite.scene import Scene, read_scene, write_scene
from gmsfm_lite.synthetic import preset, synthesize

FAST = ["--ga-iterations", "20", "--ba-iterations", "20", "--quiet"]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "scene.npz"
    write_scene(synthesize(preset("orbit-small", n_views=6), 0)[0], path)
    return path


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    """A folder of 3 overlapping 320 x 240 crops of one random texture (PNG)."""
    folder = tmp_path_factory.mktemp("images")
    rng = np.random.default_rng(0)
    small = rng.uniform(0, 255, (80, 120)).astype(np.float32)
    texture = np.clip(cv2.resize(small, (600, 400), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    for k in range(3):
        cv2.imwrite(str(folder / f"v{k}.png"), texture[40 + 10 * k: 280 + 10 * k, 60 * k: 320 + 60 * k])
    return folder


def copy_images(images: Path, dest: Path, ext: str = ".png") -> Path:
    dest.mkdir()
    for p in sorted(images.iterdir()):
        cv2.imwrite(str(dest / (p.stem + ext)), cv2.imread(str(p)))
    return dest


def one_error_line(capsys, *words) -> str:
    """The one stderr line of a failed command; it names every one of ``words``."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gmsfm-lite: error:"), err
    assert "Traceback" not in err and all(w in lines[0] for w in words), lines[0]
    return lines[0]


def warning_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("gmsfm-lite: warning:")]


# ----------------------------------------------------------------------------- options, checked before any work


def test_no_numeric_option_takes_plain_int_or_float():
    """Every numeric option goes through the validated type (finite, in range, names the flag)."""
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    plain = [f"{name} {' '.join(a.option_strings)}" for name, p in sub.choices.items()
             for a in p._actions if a.type in (int, float)]
    assert plain == []


@pytest.mark.parametrize("argv,flag", [
    (["run", "S", "--separation-threshold", "0"], "--separation-threshold"),
    (["run", "S", "--separation-threshold", "-1"], "--separation-threshold"),
    (["run", "S", "--separation-threshold", "nan"], "--separation-threshold"),
    (["run", "S", "--conf-threshold", "nan"], "--conf-threshold"),
    (["run", "S", "--conf-threshold", "inf"], "--conf-threshold"),
    (["run", "S", "--ga-iterations", "-1"], "--ga-iterations"),
    (["run", "S", "--ba-iterations", "2.5"], "--ba-iterations"),
    (["run", "S", "--device", "gpu0"], "--device"),
    (["run", "S", "--device", "gpu"], "--device"),
    (["run", "S", "--device", "mps"], "--device"),
    (["synth", "--preset", "orbit-small", "--seed", "-1"], "--seed"),
    (["synth", "--preset", "orbit-small", "--views", "5"], "--views"),
    (["synth", "--preset", "orbit-small", "--outliers", "11"], "--outliers"),
    (["predict", "I", "--max-side", "0"], "--max-side"),
    (["predict", "I", "--max-keypoints", "3"], "--max-keypoints"),
    (["predict", "I", "--intrinsics", "inf"], "--intrinsics"),
    (["predict", "I", "--mix-count", "0"], "--mix-count"),
    (["compare", "D", "--max-images", "0"], "--max-images"),
    (["compare", "D", "--device", "cuda:7"], "--device"),
    (["compare", "D", "--workers", "0"], "--workers"),
])
def test_bad_option_is_one_line_naming_the_flag(tmp_path, capsys, argv, flag):
    out = tmp_path / ("o.npz" if argv[0] in ("synth", "predict") else "o")
    argv = [str(tmp_path / "missing") if a in ("S", "I", "D") else a for a in argv]
    assert main(argv + ["--out", str(out)] if argv[0] != "compare" else argv) == 2
    one_error_line(capsys, f"argument {flag}:")
    assert not out.exists()


def test_os_errors_are_input_errors_and_bugs_say_so(scene_file, tmp_path, capsys, monkeypatch):
    """The top-level handler: an OS error on a path or a full disk exits 2, anything else 1 with a report request."""
    import errno

    import gmsfm_lite.scene

    argv = ["run", str(scene_file), "--out", str(tmp_path / "o")] + FAST
    for exc, code, words in [(PermissionError(errno.EACCES, "Permission denied", str(scene_file)), 2,
                              [str(scene_file), "Permission denied"]),
                             (OSError(errno.ENOSPC, "No space left on device"), 2, ["No space left"]),
                             (TypeError("unsupported operand"), 1, ["internal error: TypeError", "please report"])]:
        def fail(path, exc=exc):
            raise exc

        monkeypatch.setattr(gmsfm_lite.scene, "read_scene", fail)
        assert main(argv) == code
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and "Traceback" not in err and all(w in err for w in words), err
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- input files


def test_corrupt_deflate_data_names_the_file(scene_file, tmp_path, capsys):
    """Bytes flipped inside a compressed member: zlib's error becomes one line with the file and key."""
    bad = tmp_path / "corrupt.npz"
    shutil.copy(scene_file, bad)
    with zipfile.ZipFile(bad) as archive:
        member = max(archive.infolist(), key=lambda m: m.compress_size)
    data = bytearray(bad.read_bytes())
    name_len, extra_len = np.frombuffer(bytes(data[member.header_offset + 26: member.header_offset + 30]), "<u2")
    start = member.header_offset + 30 + int(name_len) + int(extra_len)
    data[start: start + 16] = b"\xff" * 16  # block type 3 does not exist: deflate itself fails
    bad.write_bytes(bytes(data))
    assert main(["run", str(bad), "--out", str(tmp_path / "o")] + FAST) == 2
    one_error_line(capsys, str(bad), member.filename.removesuffix(".npy"), "corrupt")
    assert not (tmp_path / "o").exists()


def test_all_zero_confidences_are_called_that(scene_file, tmp_path, capsys):
    scene = read_scene(scene_file)
    zero = write_scene(scene.replace(match_conf=np.zeros(scene.n_matches)), tmp_path / "zero.npz")
    for method in ("mast3r-sfm", "g-mast3r-sfm"):
        assert main(["run", str(zero), "--method", method, "--out", str(tmp_path / "o")] + FAST) == 2
        one_error_line(capsys, "every match confidence", "is 0")


def test_same_picture_twice_is_a_warning_not_a_crash(images, tmp_path, capsys):
    folder = copy_images(images, tmp_path / "imgs")
    shutil.copy(folder / "v1.png", folder / "copy.png")
    out = tmp_path / "s.npz"
    assert main(["predict", str(folder), "--out", str(out), "--max-side", "320", "--max-keypoints", "300",
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    (note,) = warning_lines(err)
    assert "copy.png" in note and "v1.png" in note and "same picture" in note
    assert read_scene(out).frontend_warnings.tolist() == [note.removeprefix("gmsfm-lite: warning: ")]


def test_truncated_image_and_broken_link_are_warnings_that_reach_report_json(images, tmp_path, capsys):
    folder = copy_images(images, tmp_path / "imgs", ".jpg")
    data = (folder / "v2.jpg").read_bytes()
    (folder / "v2.jpg").write_bytes(data[: len(data) // 2])
    os.symlink(tmp_path / "nowhere.jpg", folder / "v3.jpg")
    scene = tmp_path / "s.npz"
    assert main(["predict", str(folder), "--out", str(scene), "--max-side", "320", "--max-keypoints", "300",
                 "--quiet"]) == 0
    notes = warning_lines(capsys.readouterr().err)
    assert any("v2.jpg" in n and "truncated" in n for n in notes)
    assert any("v3.jpg" in n and "broken link" in n for n in notes)
    assert main(["run", str(scene), "--method", "mast3r-sfm", "--out", str(tmp_path / "o")] + FAST) == 0
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert any("v2.jpg" in w and "truncated" in w for w in report["warnings"])


def test_disconnected_pair_graph_warns_and_reports(scene_file, tmp_path, capsys):
    """Two copies of a scene with no pair between them: half the views cannot be registered, and it is said."""
    a = read_scene(scene_file)
    n, k, m = a.n_views, a.n_keypoints, a.n_matches
    two = Scene(view_names=np.concatenate([a.view_names, np.char.add("b_", a.view_names)]),
                image_sizes=np.tile(a.image_sizes, (2, 1)),
                kp_offsets=np.concatenate([a.kp_offsets, a.kp_offsets[1:] + k]),
                kp_xy=np.tile(a.kp_xy, (2, 1)), kp_pts3d=np.tile(a.kp_pts3d, (2, 1)), kp_conf=np.tile(a.kp_conf, 2),
                pair_index=np.concatenate([a.pair_index, a.pair_index + n]),
                match_offsets=np.concatenate([a.match_offsets, a.match_offsets[1:] + m]),
                match_kp=np.concatenate([a.match_kp, a.match_kp + k]), match_conf=np.tile(a.match_conf, 2))
    path = write_scene(two, tmp_path / "two.npz")
    assert main(["run", str(path), "--method", "mast3r-sfm", "--out", str(tmp_path / "o")] + FAST) == 0
    (note,) = warning_lines(capsys.readouterr().err)
    assert f"{n} of {2 * n} views left unregistered" in note and "2 disconnected groups" in note
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["warnings"] == [note.removeprefix("gmsfm-lite: warning: ")]
    assert len(report["unregistered"]) == n


# ----------------------------------------------------------------------------- output paths


@pytest.mark.parametrize("command", ["run", "predict", "synth", "synth --saved"])
def test_out_under_a_file_is_refused_before_any_work(scene_file, images, tmp_path, capsys, monkeypatch, command):
    (tmp_path / "f").write_text("mine")
    argv = {"run": ["run", str(scene_file), "--out", "f/o"] + FAST,
            "predict": ["predict", str(images), "--out", "f/s.npz", "--quiet"],
            "synth": ["synth", "--preset", "orbit-small", "--out", "f/s.npz"],
            "synth --saved": ["synth", "--saved", "f/d"]}[command]
    monkeypatch.chdir(tmp_path)
    t0 = time.perf_counter()
    assert main(argv) == 2
    one_error_line(capsys, "f is a file")
    assert (tmp_path / "f").read_text() == "mine" and sorted(os.listdir(tmp_path)) == ["f"]
    assert time.perf_counter() - t0 < 5  # refused up front, not after the computation


def test_unwritable_output_folder_is_refused_before_any_work(scene_file, tmp_path, capsys, monkeypatch):
    """The check writes a probe file (os.access misjudges some file systems); here that write is refused."""
    import tempfile

    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert main(["run", str(scene_file), "--out", str(tmp_path / "o")] + FAST) == 2
    one_error_line(capsys, "no write access", str(tmp_path))


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_read_only_folder_is_refused(scene_file, tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["run", str(scene_file), "--out", str(ro / "o")] + FAST) == 2
    finally:
        ro.chmod(0o755)
    one_error_line(capsys, "no write access")


def test_out_dot_is_refused_and_nothing_is_left(scene_file, tmp_path, capsys, monkeypatch):
    shutil.copy(scene_file, tmp_path / "scene.npz")
    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path), ".."):
        assert main(["run", "scene.npz", "--out", out, "--overwrite"] + FAST) == 2
        one_error_line(capsys, "current folder")
    assert os.listdir(tmp_path) == ["scene.npz"]


def test_out_naming_a_file_is_never_replaced(scene_file, tmp_path, capsys):
    mine = tmp_path / "f"
    mine.write_text("mine")
    for extra in ([], ["--overwrite"]):
        assert main(["run", str(scene_file), "--out", str(mine)] + FAST + extra) == 2
        one_error_line(capsys, "is a file")
        assert mine.read_text() == "mine"


def test_overwrite_replaces_only_gmsfm_output_and_never_the_input(scene_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scene_file), "--out", str(out)] + FAST) == 0
    assert (out / MARKER).is_file() and (out / "report.json").is_file()
    assert main(["run", str(scene_file), "--out", str(out), "--overwrite"] + FAST) == 0  # our own: replaced
    capsys.readouterr()
    shutil.copy(scene_file, out / "scene.npz")
    assert main(["run", str(out / "scene.npz"), "--out", str(out), "--overwrite"] + FAST) == 2
    one_error_line(capsys, "holds the input")
    assert read_scene(out / "scene.npz").n_views == 6
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine")
    assert main(["run", str(scene_file), "--out", str(theirs), "--overwrite"] + FAST) == 2
    one_error_line(capsys, "not written by gmsfm-lite")
    assert (theirs / "notes.txt").read_text() == "mine"


def test_synth_needs_overwrite_and_replaces_only_scene_files(scene_file, tmp_path, capsys):
    mine = tmp_path / "s.npz"
    mine.write_text("mine")
    argv = ["synth", "--preset", "orbit-small", "--views", "6", "--out", str(mine)]
    assert main(argv) == 2
    one_error_line(capsys, "exists", "--overwrite")
    assert main(argv + ["--overwrite"]) == 2
    one_error_line(capsys, "not a gmsfm-lite scene file")
    assert mine.read_text() == "mine"
    shutil.copy(scene_file, mine)
    assert main(argv + ["--overwrite", "--seed", "3"]) == 0
    assert read_scene(mine).n_views == 6


# ----------------------------------------------------------------------------- Ctrl-C, in a real process


def test_ctrl_c_during_run_is_one_line_exit_130_and_leaves_nothing(scene_file, tmp_path):
    exe = Path(sys.executable).with_name("gmsfm-lite")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "gmsfm_lite.cli"]
    # SIG_DFL: a child of a shell's background job inherits SIGINT ignored, and Python keeps it ignored
    proc = subprocess.Popen(cmd + ["run", str(scene_file), "--out", "o", "--ga-iterations", "1000000", "--quiet"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(6)  # past the start-up and well into the optimisation, which would run for minutes
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("gmsfm-lite: error: interrupted"), err
    assert os.listdir(tmp_path) == []


def test_closed_stdout_stops_quietly():
    """``gmsfm-lite ... | head``: the reader goes away; no traceback, exit 141 as for SIGPIPE."""
    proc = subprocess.Popen([sys.executable, "-m", "gmsfm_lite.cli", "synth", "--list"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # before the process has written anything
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141 and err == ""
