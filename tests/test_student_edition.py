"""The student edition of the REAL teaching notebooks (``notebooks/0*.ipynb``), built by ``gmsfm_lite.classroom``.

``tests/test_classroom.py`` tests the classroom on small fixture notebooks; this file takes the
seven notebooks a class is handed and checks what the students and the teacher get:

* the student edition holds none of the solution code: every non-trivial line between
  ``### BEGIN SOLUTION`` and ``### END SOLUTION`` is gone from every code cell; each solution
  cell is exactly the teaching cell with its region replaced by the stub; every check cell
  and every teaching cell is as it is in the source;
* each student notebook runs top to bottom with every stub in place (nbclient, this Python's
  kernel, from the student folder): no error output, every code cell ran, and each check cell
  says "not implemented yet" on stderr with nothing on stdout. Each notebook's wall time is
  printed (``-s``) and listed at the end of the module; no bound is asserted (machines differ;
  the issue's aim is at most 45 s a notebook on a laptop);
* grading three submissions of notebook 01 (the fastest with two exercises) through
  ``gmsfm-lite classroom grade`` — the teaching notebook itself, the student edition with one of
  its two exercises answered right and the other with a classic mistake, and the student
  edition untouched — gives 100 %, 50 % and 0 %, and the mistake's hint is in the graded
  notebook's check output.

The editions are built once for the module (``build_editions``, about 30 s). The seven runs
(marker ``student_run``, a minute or more each on a 2-core machine) are left out of the default
run, which already runs every student notebook top to bottom in JupyterLab (``tests/test_browser.py``
opens the student edition); run them, with their times, by
``.venv/bin/python -m pytest -m student_run tests/test_student_edition.py -s``.
"""

from __future__ import annotations

import csv
import os
import re
import shutil
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("nbgrader")
pytest.importorskip("nbclient")

from gmsfm_lite import classroom  # noqa: E402
from gmsfm_lite.classroom import BEGIN_SOLUTION, CODE_STUB, END_SOLUTION, TOTAL, build_editions  # noqa: E402
from gmsfm_lite.cli import main  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
SOURCE = REPO / "notebooks"
TEACHING = sorted(SOURCE.glob("0*.ipynb"))
STEMS = [p.stem for p in TEACHING]
#: the kernel the student notebooks run in here: this Python (written for the module, see ``kernel``)
KERNEL = "gmsfm-lite-student-edition-test"
#: the per-cell limit while a student notebook runs (generous: a loaded machine; a hang still ends)
CELL_TIMEOUT_S = 900
#: the issue's aim for one student notebook on a laptop; printed beside each time, never asserted
AIM_S = 45.0
NOT_IMPLEMENTED = "not implemented yet"
#: solution lines that say nothing about the solution, so may appear elsewhere: comments, a bare block
#: keyword, closing brackets
TRIVIAL = re.compile(r"^(#.*|(else|try|finally|except|pass|return|break|continue)\s*:?|[()\[\]{},:]+)$")
CHECK_KEY = re.compile(r'\bex\.check\(\s*"(\d\d\.\d)"')

_TIMES: dict[str, float] = {}


def test_there_are_seven_teaching_notebooks_with_exercises():
    assert STEMS == ["01_mast3r_outputs", "02_global_alignment", "03_bundle_adjustment",
                     "04_graph_based_view_pruning", "05_multi_stage_optimization", "06_pipeline_and_ablation",
                     "07_real_images"]


@pytest.fixture(scope="module")
def editions(tmp_path_factory) -> classroom.Editions:
    """The student edition and autograder of notebooks/, built once (the library function, as the CLI does)."""
    built = build_editions(SOURCE, tmp_path_factory.mktemp("classroom") / "class")
    assert sorted(built.assignments) == STEMS and built.copied == []  # every notebook has exercises
    return built


# ----------------------------------------------------------------------------- reading the cells


def nbgrader(cell) -> dict:
    return cell.get("metadata", {}).get("nbgrader") or {}


def solution_regions(source: str) -> list[tuple[int, int]]:
    """(BEGIN line, END line) index pairs of a solution cell's source."""
    lines = source.split("\n")
    begins = [i for i, line in enumerate(lines) if BEGIN_SOLUTION in line]
    ends = [i for i, line in enumerate(lines) if END_SOLUTION in line]
    assert len(begins) == len(ends) and begins, f"unpaired solution markers in:\n{source}"
    return list(zip(begins, ends))


def solution_lines(nb) -> list[tuple[str, str]]:
    """(grade_id, stripped line) for every non-trivial line inside a solution region of ``nb``."""
    found = []
    for cell in nb.cells:
        if not nbgrader(cell).get("solution"):
            continue
        lines = cell.source.split("\n")
        for begin, end in solution_regions(cell.source):
            for line in lines[begin + 1:end]:
                text = line.strip()
                if text and not TRIVIAL.match(text):
                    found.append((nbgrader(cell)["grade_id"], text))
    return found


def as_stub(source: str) -> str:
    """What the student edition must make of a solution cell: each region -> the stub at the BEGIN line's indent."""
    lines = source.split("\n")
    out, start = [], 0
    for begin, end in solution_regions(source):
        indent = lines[begin][:len(lines[begin]) - len(lines[begin].lstrip())]
        out += lines[start:begin] + [indent + CODE_STUB]
        start = end + 1
    return "\n".join(out + lines[start:])


def leaked(teaching, student) -> list[tuple[str, str]]:
    """The solution lines of ``teaching`` that appear anywhere in a code cell of ``student``."""
    code = [c.source for c in student.cells if c.cell_type == "code"]
    return [(gid, line) for gid, line in solution_lines(teaching) if any(line in text for text in code)]


def read(path: Path):
    return nbformat.read(str(path), as_version=4)


# ----------------------------------------------------------------------------- 1. no solution in the student edition


def test_the_leak_finder_finds_a_planted_solution_line():
    """The finder below is not vacuous: a solution line put back into any code cell is found."""
    teaching = read(SOURCE / "01_mast3r_outputs.ipynb")
    student = read(SOURCE / "01_mast3r_outputs.ipynb")
    for cell in student.cells:
        if nbgrader(cell).get("solution"):
            cell.source = as_stub(cell.source)
    assert leaked(teaching, student) == []
    line = "np.add.at(sums, match_pair, match_conf)"
    assert ("ex-01-1-code", line) in solution_lines(teaching)
    plain = next(c for c in student.cells if c.cell_type == "code" and not nbgrader(c))
    plain.source += f"\nx = 1; {line}  # a teaching cell that gives it away"
    assert leaked(teaching, student) == [("ex-01-1-code", line)]


@pytest.mark.slow
@pytest.mark.parametrize("stem", STEMS)
def test_student_edition_contains_no_solution_code(stem, editions):
    teaching = read(SOURCE / f"{stem}.ipynb")
    student = read(editions.student_dir / f"{stem}.ipynb")
    lines = solution_lines(teaching)
    assert len(lines) >= 3, f"{stem}: only {len(lines)} solution lines found; the markers moved?"
    assert leaked(teaching, student) == [], f"{stem}: solution lines left in the student edition"
    everything = "\n".join(c.source for c in student.cells)
    assert BEGIN_SOLUTION not in everything and END_SOLUTION not in everything


@pytest.mark.slow
@pytest.mark.parametrize("stem", STEMS)
def test_student_edition_is_the_teaching_notebook_with_stubs(stem, editions):
    """Solution cells: exactly the stub in place of each region. Check cells: source as in the teaching
    notebook, locked. Every other cell: as it is (source, metadata, id), outputs cleared."""
    teaching = read(SOURCE / f"{stem}.ipynb")
    student = read(editions.student_dir / f"{stem}.ipynb")
    assert [(c.cell_type, c.get("id")) for c in student.cells] == [(c.cell_type, c.get("id")) for c in teaching.cells]
    assert student.metadata == teaching.metadata
    n_solutions = n_checks = 0
    for index, (mine, theirs) in enumerate(zip(student.cells, teaching.cells)):
        where = f"{stem} cell {index} ({nbgrader(theirs).get('grade_id', 'teaching cell')})"
        if mine.cell_type == "code":
            assert not mine.outputs and mine.execution_count is None, f"{where}: outputs not cleared"
        if nbgrader(theirs).get("solution"):
            n_solutions += 1
            assert mine.source == as_stub(theirs.source), f"{where}: not the stub:\n{mine.source}"
            assert mine.source.count(CODE_STUB) == len(solution_regions(theirs.source))
            assert nbgrader(mine)["grade_id"] == nbgrader(theirs)["grade_id"] and nbgrader(mine)["solution"]
        elif nbgrader(theirs).get("grade"):
            n_checks += 1
            assert mine.source.encode() == theirs.source.encode(), f"{where}: the check cell changed"
            assert CHECK_KEY.search(mine.source), f"{where}: not an ex.check(...) call"
            # nbgrader adds its lock (editable/deletable false, a checksum); the teaching metadata stays
            assert {k: nbgrader(mine).get(k) for k in nbgrader(theirs)} == nbgrader(theirs)
            assert mine.metadata.get("editable") is False and mine.metadata.get("deletable") is False
        else:
            assert mine.source == theirs.source and mine.metadata == theirs.metadata, f"{where} changed"
    assert n_solutions == n_checks == len(editions.assignments[stem]) >= 1


# ----------------------------------------------------------------------------- 2. the student edition runs


@pytest.fixture(scope="module")
def kernel(tmp_path_factory):
    """A kernelspec that starts this very Python (as nbval's --nbval-current-env and the grading do)."""
    import json

    home = tmp_path_factory.mktemp("jupyter")
    folder = home / "kernels" / KERNEL
    folder.mkdir(parents=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": f"student edition test ({sys.executable})", "language": "python"}
    (folder / "kernel.json").write_text(json.dumps(spec))
    return home


def execute(path: Path, kernel_home: Path, monkeypatch) -> tuple[object, float]:
    """Run the notebook at ``path`` top to bottom from its folder; (the executed notebook, wall seconds)."""
    from nbclient import NotebookClient

    monkeypatch.setenv("JUPYTER_PATH", os.pathsep.join([str(kernel_home), os.environ.get("JUPYTER_PATH", "")]))
    nb = read(path)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name=KERNEL, allow_errors=True,
                            resources={"metadata": {"path": str(path.parent)}})
    start = time.monotonic()
    client.execute()
    return nb, time.monotonic() - start


def streams(cell, name: str) -> str:
    return "".join(o.text for o in cell.outputs if o.output_type == "stream" and o.name == name)


@pytest.mark.student_run
@pytest.mark.parametrize("stem", STEMS)
def test_student_notebook_runs_to_the_end_saying_not_implemented(stem, editions, kernel, monkeypatch):
    nb, seconds = execute(editions.student_dir / f"{stem}.ipynb", kernel, monkeypatch)
    _TIMES[stem] = seconds
    load = os.getloadavg()[0]
    print(f"\nstudent edition {stem}: {seconds:.1f} s top to bottom (aim <= {AIM_S:.0f} s on a laptop; "
          f"load average {load:.1f} on {os.cpu_count()} cores)")
    code = [(i, c) for i, c in enumerate(nb.cells) if c.cell_type == "code"]
    errors = [f"cell {i}: {o.ename}: {o.evalue}" for i, c in code for o in c.outputs if o.output_type == "error"]
    assert not errors, f"{stem}: error output with the stubs in place:\n" + "\n".join(errors)
    not_run = [i for i, c in code if c.execution_count is None]
    assert not not_run, f"{stem}: code cells {not_run} never ran"
    checks = [(i, c) for i, c in code if nbgrader(c).get("grade")]
    assert len(checks) == len(editions.assignments[stem])
    for i, cell in checks:
        key = CHECK_KEY.search(cell.source).group(1)
        err, out = streams(cell, "stderr"), streams(cell, "stdout")
        assert NOT_IMPLEMENTED in err and f"Exercise {key} " in err, f"{stem} cell {i}: stderr {err!r}"
        assert out == "", f"{stem} cell {i} ({key}): stdout {out!r} (a pass or a partial score from a stub)"
        kinds = {o.output_type for o in cell.outputs}
        assert kinds == {"stream"}, f"{stem} cell {i} ({key}): outputs {kinds}; an execute_result is a partial score"
    elsewhere = [i for i, c in code if not nbgrader(c).get("grade") and NOT_IMPLEMENTED in streams(c, "stderr")]
    assert not elsewhere, f"{stem}: cells {elsewhere} ran into a stub outside the check cells"


@pytest.fixture(scope="module", autouse=True)
def _print_times(request):
    yield
    if not _TIMES:
        return
    lines = [f"  {stem:28s} {s:6.1f} s{'' if s <= AIM_S else f'  (over the {AIM_S:.0f} s aim)'}"
             for stem, s in _TIMES.items()]
    with request.config.pluginmanager.get_plugin("capturemanager").global_and_fixture_disabled():
        print(f"\nstudent edition, top to bottom with every stub (nbclient; load average "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores):\n" + "\n".join(lines))


# ----------------------------------------------------------------------------- 3. grading three submissions

#: the graded notebook: the fastest student notebook with at least two exercises (about 40 s; 04 has
#: three exercises but runs GVP first)
GRADED = "01_mast3r_outputs"
#: the half-wrong student's answers, written as a student would (not the teaching notebook's code):
#: ex-01-1 right, ex-01-2 the classic mistake of taking the translation for the camera's centre
RIGHT_01_1 = "return np.bincount(match_pair, weights=match_conf, minlength=n_pairs).astype(float)"
WRONG_01_2 = "return cam_from_world[:, :3, 3]"
HINT_01_2 = "the translation of cam_from_world is where the world origin lands in the camera"


def answered(student_nb, answers: dict[str, str]):
    """The student edition with the stub of each solution cell named in ``answers`` (grade_id) replaced."""
    for cell in student_nb.cells:
        gid = nbgrader(cell).get("grade_id")
        if gid in answers:
            assert cell.source.count(CODE_STUB) == 1
            cell.source = cell.source.replace(CODE_STUB, answers[gid])
    return student_nb


@pytest.fixture(scope="module")
def graded(editions, tmp_path_factory):
    """``classroom grade`` of alice (the teaching notebook), bob (half wrong), carol (the stubs): (rows, notebooks).

    The graded notebooks nbgrader wrote are copied out of the grading's temporary course folder just
    before the table is read, so the test can read the check cells' output.
    """
    root = tmp_path_factory.mktemp("grading")
    subs = root / "submissions"
    for student in ("alice", "bob", "carol"):
        (subs / student).mkdir(parents=True)
    shutil.copyfile(SOURCE / f"{GRADED}.ipynb", subs / "alice" / f"{GRADED}.ipynb")
    bob = answered(read(editions.student_dir / f"{GRADED}.ipynb"),
                   {"ex-01-1-code": RIGHT_01_1, "ex-01-2-code": WRONG_01_2})
    nbformat.write(bob, subs / "bob" / f"{GRADED}.ipynb")
    shutil.copyfile(editions.student_dir / f"{GRADED}.ipynb", subs / "carol" / f"{GRADED}.ipynb")

    kept = root / "autograded"
    original = classroom._read_grades

    def keep_then_read(course, *args, **kwargs):
        shutil.copytree(course / "autograded", kept)
        return original(course, *args, **kwargs)

    out = root / "grades.csv"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(classroom, "_read_grades", keep_then_read)
        start = time.monotonic()
        code = main(["classroom", "grade", str(subs), "--autograder", str(editions.autograder_dir),
                     "--out", str(out), "--quiet"])
        print(f"\nclassroom grade: 3 submissions of {GRADED} in {time.monotonic() - start:.1f} s")
    assert code == 0
    with open(out, newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    notebooks = {}
    for path in sorted(kept.glob(f"*/{GRADED}/{GRADED}.ipynb")):
        nb = read(path)
        solutions = "\n".join(c.source for c in nb.cells if nbgrader(c).get("solution"))
        who = "bob" if WRONG_01_2 in solutions else "carol" if CODE_STUB in solutions else "alice"
        assert who not in notebooks, f"two graded notebooks look like {who}'s"
        notebooks[who] = nb
    return rows, notebooks


@pytest.mark.slow
def test_grading_all_right_half_wrong_and_stubs_gives_100_50_and_0_percent(graded):
    rows, _ = graded
    totals = {r["student"]: (r["percent"], r["passed"], r["score"], r["max_score"])
              for r in rows if r["exercise"] == TOTAL}
    assert totals == {"alice": ("100.0", "2/2", "2", "2"), "bob": ("50.0", "1/2", "1", "2"),
                      "carol": ("0.0", "0/2", "0", "2")}
    cells = {(r["student"], r["exercise"]): (r["notebook"], r["passed"], r["score"], r["note"])
             for r in rows if r["exercise"] != TOTAL}
    assert cells == {
        ("alice", "ex-01-2"): (GRADED, "yes", "1", ""), ("alice", "ex-01-1"): (GRADED, "yes", "1", ""),
        ("bob", "ex-01-2"): (GRADED, "no", "0", ""), ("bob", "ex-01-1"): (GRADED, "yes", "1", ""),
        ("carol", "ex-01-2"): (GRADED, "no", "0", ""), ("carol", "ex-01-1"): (GRADED, "no", "0", "")}


@pytest.mark.slow
def test_the_graded_notebooks_show_the_pass_the_hint_and_not_implemented(graded):
    _, notebooks = graded
    assert sorted(notebooks) == ["alice", "bob", "carol"]

    def check_output(who: str, grade_id: str) -> tuple[str, str]:
        cell = next(c for c in notebooks[who].cells if nbgrader(c).get("grade_id") == grade_id)
        return streams(cell, "stdout"), streams(cell, "stderr")

    for grade_id in ("ex-01-1", "ex-01-2"):
        out, err = check_output("alice", grade_id)
        assert out.startswith("✓ ") and err == "", (grade_id, out, err)
        out, err = check_output("carol", grade_id)
        assert out == "" and NOT_IMPLEMENTED in err, (grade_id, out, err)
    out, err = check_output("bob", "ex-01-1")
    assert out.startswith("✓ Exercise 01.1") and err == ""
    out, err = check_output("bob", "ex-01-2")
    assert out == "" and err.startswith("✗ Exercise 01.2") and f"hint: {HINT_01_2}" in err, err
