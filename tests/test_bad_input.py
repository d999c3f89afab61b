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
    (["run", "S", "--capture-order", "sometimes"], "--capture-order"),
    (["run", "S", "--conf-threshold", "inf"], "--conf-threshold"),
    (["run", "S", "--ga-iterations", "-1"], "--ga-iterations"),
    (["run", "S", "--ba-iterations", "2.5"], "--ba-iterations"),
    (["run", "S", "--device", "gpu0"], "--device"),
    (["run", "S", "--device", "gpu"], "--device"),
    (["run", "S", "--device", "mps"], "--device"),
    (["synth", "--preset", "orbit-small", "--seed", "-1"], "--seed"),
    (["synth", "--preset", "orbit-small", "--views", "5"], "--views"),
    (["synth", "--preset", "orbit-small", "--outliers", "41"], "--outliers"),
    (["synth", "--preset", "orbit-small", "--pairs", "nearest-3"], "--pairs"),
    (["predict", "I", "--pairs", "retrieval-0"], "--pairs"),
    (["compare", "D", "--pairs", "swin"], "--pairs"),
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


# ----------------------------------------------------------------------------- issue 25: data inside the ranges


def gmsfm_lite(argv: list[str], cwd: Path) -> tuple[int, list[str]]:
    """A real ``gmsfm-lite`` process: its exit code and its non-empty stderr lines."""
    exe = Path(sys.executable).with_name("gmsfm-lite")
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-m", "gmsfm_lite.cli"]
    proc = subprocess.run(cmd + argv, cwd=cwd, capture_output=True, text=True, timeout=300)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def unchecked_file(scene: Scene, path: Path, **changes) -> Path:
    """``scene`` written with ``changes`` that are not validated (a file that breaks a rule)."""
    np.savez_compressed(path, **{**scene.to_arrays(), **changes})
    return path


def test_robust_kernel_exponent_is_checked_at_the_config():
    """g = 1 divided by zero inside the LM solver mid-run; g > 2 breaks IRLS's descent argument. Both configs refuse.

    The range is the mathematical one: IRLS needs ``rho'(r) / r`` non-increasing, which holds
    exactly for g <= 2 (checked here on a grid of r, where g = 2.5 fails it).
    """
    import torch

    from gmsfm_lite.alignment import AlignmentConfig
    from gmsfm_lite.bundle_adjustment import BAConfig
    from gmsfm_lite.errors import ConfigError
    from gmsfm_lite.levenberg_marquardt import irls_weight

    for config in (BAConfig, AlignmentConfig):
        for g, words in [(1, "g - 1 = 0"), (1.0, "g - 1 = 0"), (2.5, "not concave"), (3, "not concave"),
                         (0, "g <= 0"), (-0.5, "g <= 0"), (float("nan"), "finite"), (float("inf"), "finite")]:
            with pytest.raises(ConfigError, match=words) as info:
                config(robust_g=g)
            assert f"{config.__name__}.robust_g" in str(info.value) and "0 < g <= 2" in str(info.value)
        for g in (0.5, 0.999, 1.001, 1.5, 2):
            assert config(robust_g=g).robust_g == g
    r = torch.linspace(1e-3, 50, 2000, dtype=torch.float64)
    for g in (0.5, 1.5, 2.0):
        assert (torch.diff(irls_weight(r, torch.ones_like(r), g, 1e-6)) <= 1e-12).all()
    assert (torch.diff(irls_weight(r, torch.ones_like(r), 2.5, 1e-6)) > 0).any()


def test_zero_overlap_pair_keeps_the_floor_of_the_confidence_scale(images, monkeypatch):
    """A pair with two-view geometry whose overlap measures 0 had every match confidence set to 0.

    Now its triangulated inliers sum to MIN_PAIR_SUM (one MASt3R match at its lowest
    confidence, far below GVP's 1,000), and its matches keep their relative weights.
    """
    import dataclasses

    from gmsfm_lite.datasets import load_images_folder
    from gmsfm_lite.frontends import classical
    from gmsfm_lite.gvp import GVPConfig
    from gmsfm_lite.scene import MIN_CONFIDENCE

    loaded = load_images_folder(images)
    config = classical.ClassicalConfig(max_side=320, max_keypoints=300)
    plain = classical.run_classical(loaded, dataclasses.replace(config, pair_sum_model=None), progress=False)
    monkeypatch.setattr(classical, "pair_overlap", lambda *args, **kwargs: 0.0)
    floored = classical.run_classical(loaded, config, progress=False)
    geometry = np.flatnonzero(floored.pair_geometry_inliers > 0)
    assert len(geometry) >= 2  # the crops overlap: their pairs have two-view geometry
    np.testing.assert_allclose(floored.pair_inlier_confidence[geometry], classical.MIN_PAIR_SUM, rtol=1e-9)
    for p in geometry:
        rows = floored.scene.match_rows(p)
        conf, before = floored.scene.match_conf[rows], plain.scene.match_conf[rows]
        assert conf.min() >= MIN_CONFIDENCE
        np.testing.assert_allclose(conf / conf.sum(), before / before.sum(), rtol=1e-9)
    assert floored.pair_inlier_confidence.max() < GVPConfig().conf_threshold / 100


@pytest.mark.parametrize("name,change,words", [
    ("tiny_conf", lambda s: {"match_conf": np.full(s.n_matches, 1e-300)}, ["'match_conf'", "at least 1e-12", "1e-300"]),
    ("zero_pointmaps", lambda s: {"kp_pts3d": np.zeros_like(s.kp_pts3d)}, ["'kp_pts3d'", "in front of the camera"]),
    ("zero_kp_conf", lambda s: {"kp_conf": np.zeros(s.n_keypoints)}, ["'kp_conf'", "confidence of 0 at every"]),
    ("keypoints_outside", lambda s: {"kp_xy": s.kp_xy + 1e5}, ["'kp_xy'", "outside their image", "view_000"]),
])
def test_values_no_run_can_use_are_refused_at_load_naming_the_key(scene_file, tmp_path, capsys, name, change, words):
    """Before: 1e-300 confidences crashed Louvain (exit 1); the others ran GVP into "the views share nothing"."""
    scene = read_scene(scene_file)
    bad = unchecked_file(scene, tmp_path / f"{name}.npz", **change(scene))
    for method in ("g-mast3r-sfm", "mast3r-sfm"):
        t0 = time.perf_counter()
        assert main(["run", str(bad), "--method", method, "--out", str(tmp_path / "o")] + FAST) == 2
        one_error_line(capsys, str(bad), *words)
        assert time.perf_counter() - t0 < 5 and not (tmp_path / "o").exists()  # refused on reading


def test_verified_matches_without_confidence_are_called_that(scene_file):
    """GVP said "the views share nothing" when matches pass the verification but weigh 0."""
    from gmsfm_lite.errors import ReconstructionError
    from gmsfm_lite.gvp import gvp, verify_pairs

    scene = read_scene(scene_file)
    inlier = verify_pairs(scene).inlier
    weightless = scene.replace(match_conf=np.where(inlier, 0.0, scene.match_conf))
    assert weightless.match_conf.any()  # the pipeline's "every confidence is 0" does not apply
    with pytest.raises(ReconstructionError, match=f"{int(inlier.sum())} matches pass the geometric verification, "
                                                  "but every one has confidence 0"):
        gvp(weightless)


def test_gvp_without_any_verified_weight_names_the_stage_that_stopped_the_matches():
    """Each way a verification can end with nothing: too few matches, or the count each step kept."""
    from gmsfm_lite.gvp import GVPConfig, Verification, no_edge_reason

    def verification(n_matches, n_ransac, n_cheirality, n_in_image):
        p = len(n_matches)
        return Verification(focals=np.ones(3), intrinsics=np.tile(np.eye(3), (3, 1, 1)), inlier=np.zeros(0, bool),
                            raw_conf=np.ones(p), inlier_conf=np.zeros(p), n_matches=np.array(n_matches),
                            n_ransac=np.array(n_ransac), n_cheirality=np.array(n_cheirality),
                            n_in_image=np.array(n_in_image), n_inliers=np.zeros(p, np.int64),
                            cam_j_from_cam_i=np.full((p, 4, 4), np.nan))

    few = no_edge_reason(verification([3, 14, 9], [0, 0, 0], [0, 0, 0], [0, 0, 0]), GVPConfig())
    assert "no pair has the 15 matches" in few and "the most: 14" in few
    stages = no_edge_reason(verification([40, 30, 2], [25, 12, 0], [20, 3, 0], [4, 0, 0]), GVPConfig())
    assert all(w in stages for w in ("of the 2 pairs with at least 15 matches (70 matches)", "F-RANSAC kept 37",
                                     "23 lie in front of both cameras", "4 inside both images",
                                     "0 pass the pointmap transfer check"))


def test_given_focals_inside_the_range_are_taken(images):
    """The range is 0.25-10 x the diagonal (400 px for these 320 x 240 images), ends included."""
    from gmsfm_lite.datasets import load_images_folder
    from gmsfm_lite.errors import ConfigError
    from gmsfm_lite.frontends.classical import ClassicalConfig, _working_intrinsics

    loaded = load_images_folder(images)
    for focal in (100.0, 480.0, 4000.0):
        K, label = _working_intrinsics(loaded, focal, ClassicalConfig())
        np.testing.assert_allclose(K[:, 0, 0], focal)
        assert label == f"focal {focal:g} px (files)"
    for focal in (99.9, 4000.1):
        with pytest.raises(ConfigError, match="outside 0.25-10 x the image diagonal"):
            _working_intrinsics(loaded, focal, ClassicalConfig())
    K = np.tile(np.diag([480.0, 480.0, 1.0]), (3, 1, 1))
    K[2, 1, 1] = 5000.0  # fy of the last view
    with pytest.raises(ConfigError, match="5000 px .* for v2.png"):
        _working_intrinsics(loaded, K, ClassicalConfig())


@pytest.mark.parametrize("focal", ["1e-300", "1e300", "50"])
def test_given_focal_outside_what_the_pointmaps_can_hold_is_refused(images, tmp_path, capsys, focal):
    """Before: 1e-300 crashed (exit 1) and 1e300 wrote a nonsense scene (exit 0). The images are 320 x 240."""
    out = tmp_path / "s.npz"
    assert main(["predict", str(images), "--out", str(out), "--intrinsics", focal, "--quiet"]) == 2
    one_error_line(capsys, "focal length", "0.25-10 x the image diagonal", "100-4000 px", "v0.png")
    assert not out.exists()


@pytest.mark.parametrize("kind", ["all NaN", "all identity"])
def test_ground_truth_that_cannot_evaluate_is_said_before_the_run(scene_file, tmp_path, capsys, monkeypatch, kind):
    """Before: the whole run, then "tau must be > 0" (identity) or "need at least 3 registered views" (NaN), exit 2.

    Now the run warns before any work, goes ahead, and writes everything but metrics.
    """
    import warnings

    import gmsfm_lite.pipeline
    from gmsfm_lite.errors import GmsfmWarning

    scene = read_scene(scene_file)
    n = scene.n_views
    gt = np.full((n, 4, 4), np.nan) if kind == "all NaN" else np.tile(np.eye(4), (n, 1, 1))
    path = write_scene(scene.replace(gt_cam_from_world=gt), tmp_path / "gt.npz")
    assert main(["run", str(path), "--out", str(tmp_path / "o")] + FAST) == 0
    notes = warning_lines(capsys.readouterr().err)
    assert len(notes) == 1 and "ground truth:" in notes[0] and "not evaluated" in notes[0], notes
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["warnings"] == [notes[0].removeprefix("gmsfm-lite: warning: ")]
    assert set(report["metrics"]) == ({"pruning"} if scene.gt_outlier is not None else set())  # no pose metrics

    def stop(*args, **kwargs):
        raise RuntimeError("the first step of the work")

    monkeypatch.setattr(gmsfm_lite.pipeline, "prepare", stop)
    with warnings.catch_warnings(record=True) as caught, pytest.raises(RuntimeError, match="first step"):
        warnings.simplefilter("always")
        gmsfm_lite.pipeline.run(read_scene(path))
    assert any(issubclass(w.category, GmsfmWarning) and "ground truth:" in str(w.message) for w in caught)


@pytest.mark.parametrize("content", ["text", "sparse 2 GB", "a .npy"])
def test_a_file_that_is_not_an_npz_is_called_that_never_a_pickle(tmp_path, content):
    """A text file or a 2 GB sparse file was "pickled data ... load it unsafely using allow_pickle"."""
    bad = tmp_path / "bad.npz"
    if content == "text":
        bad.write_text("view_names,image_sizes\na.jpg,640x480\n")
    elif content == "sparse 2 GB":
        with open(bad, "wb") as fh:
            fh.truncate(2 * 1024**3)
    else:
        with open(bad, "wb") as fh:
            np.save(fh, np.zeros(3))
    t0 = time.perf_counter()
    code, lines = gmsfm_lite(["run", str(bad), "--out", "o", "--quiet"], tmp_path)
    assert code == 2 and len(lines) == 1 and lines[0].startswith("gmsfm-lite: error:"), lines
    assert "pickle" not in lines[0] and str(bad) in lines[0]
    expect = {"text": "not a .npz archive", "sparse 2 GB": "not a .npz archive", "a .npy": "a single array (.npy)"}
    assert expect[content] in lines[0], lines[0]
    assert time.perf_counter() - t0 < 60 and sorted(os.listdir(tmp_path)) == ["bad.npz"]


def _add_zero_member(path: Path, key: str, n_values: int) -> None:
    """Append member ``key`` to the archive: a float64 array of ``n_values`` zeros, streamed (it compresses ~1000x)."""
    header = {"descr": "<f8", "fortran_order": False, "shape": (n_values,)}
    chunk = bytes(8 * 2**17)
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open(f"{key}.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, header)
            for _ in range(n_values // 2**17):
                fh.write(chunk)


def test_a_member_that_expands_to_hundreds_of_mb_is_refused_before_it_is_read(scene_file, tmp_path, monkeypatch):
    """Its declared size and .npy header are checked first: a wrong shape, an unknown key or too much memory."""
    import tracemalloc

    import gmsfm_lite.scene
    from gmsfm_lite.errors import SceneFormatError

    scene = read_scene(scene_file)
    n_values = 40 * 2**20  # 320 MB of float64 once read
    arrays = scene.to_arrays()
    bomb, unknown = tmp_path / "bomb.npz", tmp_path / "unknown.npz"
    np.savez_compressed(bomb, **{k: v for k, v in arrays.items() if k != "kp_conf"})
    _add_zero_member(bomb, "kp_conf", n_values)
    np.savez_compressed(unknown, **arrays)
    _add_zero_member(unknown, "notes", n_values)
    assert bomb.stat().st_size < 5e6  # small on disk
    tracemalloc.start()
    try:
        with pytest.raises(SceneFormatError, match=rf"'kp_conf': must have shape \({scene.n_keypoints},\), "
                                                   rf"got \({n_values},\)"):
            read_scene(bomb)
        assert read_scene(unknown).n_views == scene.n_views  # keys the format does not know are not read at all
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6, f"{peak / 1e6:.0f} MB allocated while reading"
    monkeypatch.setattr(gmsfm_lite.scene, "memory_bytes", lambda: 100_000)  # a consistent scene, too large
    with pytest.raises(SceneFormatError, match="more than this machine's"):
        read_scene(scene_file)


def test_broken_colmap_text_model_names_the_file_and_line(tmp_path):
    """A broken cameras.txt beside no images.txt was "COLMAP model file missing: cameras.bin"."""
    from gmsfm_lite.colmap_io import read_colmap
    from gmsfm_lite.datasets import load_dataset
    from gmsfm_lite.errors import DatasetError

    scene = tmp_path / "scene"
    (scene / "images" / "dslr_images_undistorted").mkdir(parents=True)
    calib = scene / "dslr_calibration_undistorted"
    calib.mkdir()
    (calib / "cameras.txt").write_text("# a comment\n1 PINHOLE 640 480 500 500 320\n")
    with pytest.raises(DatasetError, match=r"cameras.txt line 2: PINHOLE needs 4 params"):
        load_dataset(scene)
    (calib / "cameras.txt").write_text("1 PINHOLE 640 480 500 500 320 240\n")
    with pytest.raises(DatasetError, match="COLMAP model file missing: .*images.txt"):
        load_dataset(scene)
    (calib / "cameras.txt").write_bytes(b"1 PINHOLE 640 480 500 500 320 240\n\xff\xfe\n")
    (calib / "images.txt").write_text("")
    with pytest.raises(DatasetError, match=r"cameras.txt line 2: not UTF-8 text"):
        read_colmap(calib)
    with pytest.raises(DatasetError, match="no COLMAP model in"):
        read_colmap(tmp_path)


@pytest.mark.parametrize("argv", [["eth3d", "--root", "FILE", "--no-colmap"],
                                  ["eth3d", "--root", "FILE", "--scenes", "s", "--no-colmap"],
                                  ["predict", "FILE/images", "--out", "s.npz"],
                                  ["predict", "FILE/images", "--frontend", "mast3r", "--out", "s.npz"]])
def test_a_file_given_as_a_folder_is_called_a_file(tmp_path, capsys, monkeypatch, argv):
    """A plain file as --root (or on the way to a dataset) "does not exist"."""
    (tmp_path / "FILE").write_text("not a folder")
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    one_error_line(capsys, "FILE is a file, not a folder")


def test_mast3r_run_files_are_read_as_safely_as_scene_files(tmp_path):
    """A text file was "pickled data ... allow_pickle"; a pointmap larger than its image was read whole first."""
    from gmsfm_lite.errors import DatasetError
    from gmsfm_lite.frontends import load_mast3r_folder, save_mast3r_folder

    rng = np.random.default_rng(0)
    sizes = np.array([[8, 6], [8, 6]])
    pms = [np.concatenate([rng.normal(0, 1, (6, 8, 2)), rng.uniform(1, 3, (6, 8, 1))], axis=2) for _ in sizes]
    confs = [rng.uniform(1, 10, (6, 8)) for _ in sizes]
    xy = np.array([[1.0, 1.0], [2.0, 3.0], [5.0, 4.0]])
    run = save_mast3r_folder(tmp_path / "run", ["a", "b"], sizes, pms, confs, {(0, 1): (xy, xy + 1, np.ones(3))})
    assert load_mast3r_folder(run).n_matches == 3
    (run / "pointmap_0001.npz").write_text("pts3d: see the other file\n")
    with pytest.raises(DatasetError, match="pointmap_0001.npz: file: is not a .npz archive .*: it holds text") as info:
        load_mast3r_folder(run)
    assert "pickle" not in str(info.value)
    np.savez_compressed(run / "pointmap_0001.npz", pts3d=np.ones((600, 800, 3)), conf=confs[1])
    with pytest.raises(DatasetError, match=r"pointmap_0001.npz: array 'pts3d': must have shape \(6, 8, 3\), "
                                           r"got \(600, 800, 3\)"):
        load_mast3r_folder(run)
