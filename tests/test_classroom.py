"""The classroom (issue 26): one source, two editions, and grading through nbgrader.

Fixture notebooks in ``tmp_path`` follow the exercise conventions of ``docs/classroom.md``:
two graded notebooks of two exercises each, and one without exercises. Their check
function is defined in the notebook itself: a pass on stdout, anything else on stderr,
never raising; it also checks that the kernel is this test's Python (the grading kernel; that the
package imports there is ``tests/test_student_edition.py``'s grading of notebook 01). They import
nothing heavy, so that grading seven of them stays quick.
The tests marked ``slow`` run notebooks through nbgrader (several seconds each).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbgrader")

from gmsfm_lite.classroom import CODE_STUB, TOTAL, build_editions, grade_submissions  # noqa: E402
from gmsfm_lite.cli import main  # noqa: E402

CHECK_HELPER = f'''\
import sys


def check(label, got_fn, want_fn, *args):
    """Print a pass on stdout; a failure or "not implemented yet" on stderr (never raise)."""
    if sys.prefix != {sys.prefix!r}:
        print(f"{{label}}: wrong kernel {{sys.executable}}", file=sys.stderr)
        return
    try:
        got = got_fn(*args)
    except NotImplementedError:
        print(f"{{label}}: not implemented yet", file=sys.stderr)
        return
    want = want_fn(*args)
    if got == want:
        print(f"{{label}}: pass")
    else:
        print(f"{{label}}: expected {{want!r}}, got {{got!r}}", file=sys.stderr)
'''

#: notebook -> exercises: (function name, its solution line(s), the reference as a lambda)
EXERCISES = {
    "01_squares": [("square", "y = x * x\n        return y", "lambda x: x * x"),
                   ("cube", "return x * x * x", "lambda x: x ** 3")],
    "02_signs": [("double", "return 2 * x", "lambda x: x + x"),
                 ("negate", "return -x", "lambda x: 0 - x")],
}
WRONG = "return 0"  # a wrong answer for any of them (at x = 3)


def solution_cell(nb_id: int, k: int, name: str, body: str):
    cell = nbformat.v4.new_code_cell(
        f"def {name}(x):\n    \"\"\"Exercise {nb_id:02d}.{k}.\"\"\"\n    for _ in range(1):  # a nested body\n"
        f"        ### BEGIN SOLUTION\n        {body}\n        ### END SOLUTION")
    cell.metadata["nbgrader"] = {"grade": False, "grade_id": f"ex-{nb_id:02d}-{k}-code", "locked": False,
                                 "schema_version": 3, "solution": True, "task": False}
    return cell


def check_cell(nb_id: int, k: int, name: str, reference: str):
    cell = nbformat.v4.new_code_cell(f'check("{nb_id:02d}.{k}", {name}, {reference}, 3)')
    cell.metadata["nbgrader"] = {"grade": True, "grade_id": f"ex-{nb_id:02d}-{k}", "locked": True, "points": 1,
                                 "schema_version": 3, "solution": False, "task": False}
    return cell


def make_notebook(stem: str, exercises) -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb_id = int(stem[:2])
    nb.cells = [nbformat.v4.new_markdown_cell(f"# Notebook {stem}"), nbformat.v4.new_code_cell(CHECK_HELPER)]
    for k, (name, body, reference) in enumerate(exercises, 1):
        nb.cells += [nbformat.v4.new_markdown_cell(f"## Exercise {nb_id:02d}.{k}: `{name}`"),
                     solution_cell(nb_id, k, name, body), check_cell(nb_id, k, name, reference)]
    nb.cells.append(nbformat.v4.new_code_cell("print('the end')"))
    return nb


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("source")
    for stem, exercises in EXERCISES.items():
        nbformat.write(make_notebook(stem, exercises), folder / f"{stem}.ipynb")
    plain = nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell("# Reading"),
                                            nbformat.v4.new_code_cell("x = 1")])
    nbformat.write(plain, folder / "03_reading.ipynb")
    return folder


@pytest.fixture(scope="module")
def built(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("build") / "classroom"
    assert main(["classroom", "build", str(out), "--source", str(source)]) == 0
    return out


def solution_lines(stem: str) -> list[str]:
    return [line.strip() for _, body, _ in EXERCISES[stem] for line in body.split("\n")]


def cells_with(nb, key: str) -> list:
    return [c for c in nb.cells if c.metadata.get("nbgrader", {}).get(key)]


@pytest.mark.slow
def test_student_edition_has_stubs_and_the_checks_unchanged(source, built):
    student = built / "student"
    assert sorted(p.name for p in student.glob("*.ipynb")) == ["01_squares.ipynb", "02_signs.ipynb",
                                                                "03_reading.ipynb"]
    for stem in EXERCISES:
        src = nbformat.read(source / f"{stem}.ipynb", 4)
        nb = nbformat.read(student / f"{stem}.ipynb", 4)
        text = "\n".join(c.source for c in nb.cells)
        assert not [line for line in solution_lines(stem) if line in text]
        assert "BEGIN SOLUTION" not in text and "END SOLUTION" not in text
        for cell in cells_with(nb, "solution"):  # the stub at the region's indentation, the rest kept
            assert cell.source.split("\n")[-1] == f"        {CODE_STUB}"
            assert cell.source.split("\n")[2] == "    for _ in range(1):  # a nested body"
        assert [c.source for c in cells_with(nb, "grade")] == [c.source for c in cells_with(src, "grade")]
        assert all(c.metadata["nbgrader"]["locked"] for c in cells_with(nb, "grade"))
        assert [c.source for c in nb.cells if "nbgrader" not in c.metadata] == \
            [c.source for c in src.cells if "nbgrader" not in c.metadata]
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")
    assert (student / "03_reading.ipynb").read_bytes() == (source / "03_reading.ipynb").read_bytes()
    autograder = built / "autograder"
    for name in ("nbgrader_config.py", "gradebook.db", "classroom.json", "source/01_squares/01_squares.ipynb",
                 "release/02_signs/02_signs.ipynb"):
        assert (autograder / name).is_file(), name


@pytest.mark.slow
def test_student_edition_runs_to_the_end_saying_not_implemented(built, tmp_path):
    from nbclient import NotebookClient

    for stem in EXERCISES:
        nb = nbformat.read(built / "student" / f"{stem}.ipynb", 4)
        NotebookClient(nb, timeout=120, resources={"metadata": {"path": str(built / "student")}}).execute()
        checks = cells_with(nb, "grade")
        assert all(o.output_type != "error" for c in nb.cells if c.cell_type == "code" for o in c.outputs)
        assert [[(o.name, o.text.split(": ", 1)[1]) for o in c.outputs] for c in checks] == \
            [[("stderr", "not implemented yet\n")]] * len(checks)
        assert nb.cells[-1].outputs[0].text == "the end\n"


def submission(built: Path, stem: str, answers: list[str] | None) -> nbformat.NotebookNode:
    """The student edition of ``stem`` with the stubs replaced by ``answers`` (None: left as handed out)."""
    nb = nbformat.read(built / "student" / f"{stem}.ipynb", 4)
    for cell, answer in zip(cells_with(nb, "solution"), answers or []):
        cell.source = cell.source.replace(CODE_STUB, answer)
    return nb


@pytest.fixture(scope="module")
def graded(built, tmp_path_factory):
    """Four students: alice all correct, bob half wrong, carol the stubs, dave a doctored check cell and no 02."""
    root = tmp_path_factory.mktemp("grading")
    subs = root / "submissions"
    right = {stem: [body for _, body, _ in ex] for stem, ex in EXERCISES.items()}
    plan = {"alice": {stem: right[stem] for stem in EXERCISES},
            "bob": {stem: [right[stem][0], WRONG] for stem in EXERCISES},
            "carol": {stem: None for stem in EXERCISES}}
    for student, notebooks in plan.items():
        (subs / student).mkdir(parents=True)
        for stem, answers in notebooks.items():
            nbformat.write(submission(built, stem, answers), subs / student / f"{stem}.ipynb")
    dave = submission(built, "01_squares", None)  # stubs, and checks edited to always pass
    for cell in cells_with(dave, "grade"):
        cell.source = 'print("pass")'
        cell.metadata["nbgrader"]["locked"] = False
        cell.metadata["editable"] = True
    (subs / "dave").mkdir()
    nbformat.write(dave, subs / "dave" / "01_squares.ipynb")
    out = root / "grades.csv"
    code = main(["classroom", "grade", str(subs), "--autograder", str(built / "autograder"), "--out", str(out),
                 "--quiet"])
    assert code == 0
    with open(out, newline="") as handle:
        return list(csv.DictReader(handle)), root


def totals(rows) -> dict[str, float]:
    return {r["student"]: float(r["percent"]) for r in rows if r["exercise"] == TOTAL}


@pytest.mark.slow
def test_grades_all_right_half_wrong_stubs(graded):
    rows, _ = graded
    assert list(rows[0]) == ["student", "notebook", "exercise", "passed", "score", "max_score", "percent", "note"]
    assert totals(rows) == {"alice": 100.0, "bob": 50.0, "carol": 0.0, "dave": 0.0}
    bob = {(r["notebook"], r["exercise"]): (r["passed"], r["score"]) for r in rows if r["student"] == "bob"}
    assert bob[("01_squares", "ex-01-1")] == ("yes", "1") and bob[("01_squares", "ex-01-2")] == ("no", "0")
    assert {r["max_score"] for r in rows if r["exercise"] != TOTAL} == {"1"}
    assert len([r for r in rows if r["exercise"] != TOTAL]) == 4 * 4


@pytest.mark.slow
def test_an_edited_check_is_restored_and_a_missing_notebook_is_zero(graded):
    rows, _ = graded
    dave = [r for r in rows if r["student"] == "dave" and r["exercise"] != TOTAL]
    assert [(r["notebook"], r["score"], r["note"]) for r in dave] == [
        ("01_squares", "0", ""), ("01_squares", "0", ""), ("02_signs", "0", "missing"), ("02_signs", "0", "missing")]


@pytest.mark.slow
def test_grading_refuses_to_replace_a_table_without_overwrite(graded, built, capsys):
    _, root = graded
    before = (root / "grades.csv").read_bytes()
    code = main(["classroom", "grade", str(root / "submissions"), "--autograder", str(built / "autograder"),
                 "--out", str(root / "grades.csv"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "--overwrite" in err
    assert (root / "grades.csv").read_bytes() == before
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # no temporary file left


def one_error_line(capsys, argv, *words) -> str:
    code = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("gmsfm-lite: error: "), captured.err
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


def test_build_bad_sources_are_one_line(tmp_path, capsys):
    out = str(tmp_path / "out")
    one_error_line(capsys, ["classroom", "build", out, "--source", str(tmp_path / "nope")], "no such folder")
    (tmp_path / "empty").mkdir()
    one_error_line(capsys, ["classroom", "build", out, "--source", str(tmp_path / "empty")], "no notebooks")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "01_x.ipynb").write_text("this is not JSON")
    one_error_line(capsys, ["classroom", "build", out, "--source", str(tmp_path / "broken")],
                   "01_x.ipynb", "not a Jupyter notebook")
    (tmp_path / "unpaired").mkdir()
    nb = make_notebook("01_squares", EXERCISES["01_squares"])
    nb.cells[3].source = nb.cells[3].source.replace("### END SOLUTION", "")
    nbformat.write(nb, tmp_path / "unpaired" / "01_squares.ipynb")
    one_error_line(capsys, ["classroom", "build", out, "--source", str(tmp_path / "unpaired")],
                   "ex-01-1-code", "in pairs")
    (tmp_path / "unlocked").mkdir()
    nb = make_notebook("01_squares", EXERCISES["01_squares"])
    nb.cells[4].metadata["nbgrader"]["locked"] = False
    nbformat.write(nb, tmp_path / "unlocked" / "01_squares.ipynb")
    one_error_line(capsys, ["classroom", "build", out, "--source", str(tmp_path / "unlocked")], "locked")
    assert not (tmp_path / "out").exists()


def test_grade_bad_inputs_are_one_line(tmp_path, capsys):
    subs = tmp_path / "subs"
    (subs / "alice").mkdir(parents=True)
    nbformat.write(make_notebook("01_squares", EXERCISES["01_squares"]), subs / "alice" / "01_squares.ipynb")
    not_one = tmp_path / "not-an-autograder"
    not_one.mkdir()
    out = str(tmp_path / "grades.csv")
    one_error_line(capsys, ["classroom", "grade", str(subs), "--autograder", str(not_one), "--out", out],
                   "not an autograder folder")
    one_error_line(capsys, ["classroom", "grade", str(subs), "--autograder", str(tmp_path / "nope"), "--out", out],
                   "no such folder")
    assert not (tmp_path / "grades.csv").exists()


@pytest.mark.slow
def test_grade_bad_submissions_are_one_line(built, tmp_path, capsys):
    autograder = str(built / "autograder")
    out = str(tmp_path / "grades.csv")
    args = ["--autograder", autograder, "--out", out]
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "nope"), *args], "no such folder")
    (tmp_path / "empty" / "alice").mkdir(parents=True)
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "empty"), *args], "no graded notebooks")
    (tmp_path / "loose").mkdir()
    (tmp_path / "loose" / "01_squares.ipynb").write_text("{}")
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "loose"), *args], "<student>/<notebook>.ipynb")
    (tmp_path / "broken" / "bob").mkdir(parents=True)
    (tmp_path / "broken" / "bob" / "01_squares.ipynb").write_text('{"cells": 3}')
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "broken"), *args], "bob", "not a Jupyter notebook")
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "empty"), "--autograder", str(built), "--out", out],
                   "did you mean")
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "empty"), "--autograder", autograder, "--out",
                            str(tmp_path / "grades.txt")], ".csv")
    assert not (tmp_path / "grades.csv").exists()


def test_default_source_is_the_checkouts_notebooks():
    from gmsfm_lite.classroom import default_source

    folder = default_source()
    assert folder == Path(__file__).resolve().parent.parent / "notebooks"



def test_code_that_touches_what_the_checks_rely_on_is_flagged(tmp_path):
    from gmsfm_lite.classroom import _review_note

    src = make_notebook("01_squares", EXERCISES["01_squares"])
    nbformat.write(src, tmp_path / "source.ipynb")
    honest = copy_of(src)
    honest.cells[3].source = honest.cells[3].source.replace("y = x * x", "y = x ** 2")
    nbformat.write(honest, tmp_path / "honest.ipynb")
    assert _review_note(tmp_path / "honest.ipynb", tmp_path / "source.ipynb") == ""
    sly = copy_of(src)
    sly.cells[3].source = sly.cells[3].source.replace("y = x * x", "import sys; sys.stderr = sys.stdout; y = 0")
    sly.cells.insert(2, nbformat.v4.new_code_cell("check = lambda *a: print('pass')"))
    nbformat.write(sly, tmp_path / "sly.ipynb")
    note = _review_note(tmp_path / "sly.ipynb", tmp_path / "source.ipynb")
    assert note.startswith("review: ") and "sys.stderr" in note and "check=" in note


def test_a_source_without_exercises_is_copied_and_has_nothing_to_grade(tmp_path, capsys):
    (tmp_path / "src").mkdir()
    plain = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x = 1")])
    nbformat.write(plain, tmp_path / "src" / "01_a.ipynb")
    assert main(["classroom", "build", str(tmp_path / "out"), "--source", str(tmp_path / "src")]) == 0
    assert "nothing to grade" in capsys.readouterr().err
    assert (tmp_path / "out" / "student" / "01_a.ipynb").read_bytes() == (tmp_path / "src" / "01_a.ipynb").read_bytes()
    (tmp_path / "subs" / "alice").mkdir(parents=True)
    one_error_line(capsys, ["classroom", "grade", str(tmp_path / "subs"), "--autograder",
                            str(tmp_path / "out" / "autograder"), "--out", str(tmp_path / "g.csv")],
                   "no graded notebooks")


def copy_of(nb):
    return nbformat.reads(nbformat.writes(nb), 4)
