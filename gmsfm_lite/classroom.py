"""The classroom: one source, two editions, and grading, on top of nbgrader.

The teaching notebooks in ``notebooks/`` are the single source: complete, with the
solutions in place. Exercise cells carry nbgrader's metadata (``docs/classroom.md``):

* a **solution cell** (``"solution": true``) holds the student's code region between
  ``### BEGIN SOLUTION`` and ``### END SOLUTION`` lines;
* a **check cell** (``"grade": true, "locked": true, "points": N``) calls a check that
  prints its verdict: a pass on stdout, a failure, a hint or "not implemented yet" on
  stderr, without raising, so the notebook always runs to its end.

Two functions make the classroom out of that:

:func:`build_editions` writes the **student edition** (each solution region replaced
by ``raise NotImplementedError("not implemented yet")``, checks kept, outputs cleared)
and the **autograder** (an nbgrader course folder: ``nbgrader_config.py``, the
gradebook, ``source/`` and ``release/``, one nbgrader assignment per notebook, named
after the notebook's stem, plus ``classroom.json``, which lists the exercises).

:func:`grade_submissions` runs ``nbgrader autograde`` on the notebooks the students
handed in (``SUBMISSIONS/<student>/<notebook>.ipynb``) and writes one CSV table.
nbgrader puts the locked check cells back from the source before it runs a notebook,
so an edited check counts for nothing; it then gives a check cell its points unless
its output holds an error or a stderr stream (``nbgrader.utils.determine_grade``).

Both run nbgrader's command line in a subprocess (``python -m nbgrader``) with this
Python: the same environment, nbgrader's own state kept out of this process, and
Jupyter settings of the user's home folder kept out of the grading.
"""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from .errors import ClassroomError, GmsfmWarning

#: what a solution region becomes in the student edition (indented as the region's BEGIN line)
CODE_STUB = 'raise NotImplementedError("not implemented yet")'
BEGIN_SOLUTION = "### BEGIN SOLUTION"
END_SOLUTION = "### END SOLUTION"
#: the per-cell time limit while grading, in seconds (a slow laptop; some cells take a minute)
CELL_TIMEOUT = 600
#: the file that marks a folder as an autograder written by :func:`build_editions`
MANIFEST = "classroom.json"
MANIFEST_FORMAT = "gmsfm-lite classroom autograder"
#: the columns of the grades table; a row with exercise ``TOTAL`` sums one student's exercises
CSV_COLUMNS = ("student", "notebook", "exercise", "passed", "score", "max_score", "percent", "note")
TOTAL = "TOTAL"
#: the kernel the grading runs notebooks in: this Python (a kernelspec written for the run, see _grading_env)
GRADER_KERNEL = "gmsfm-lite-grader"

_NBGRADER_CONFIG = f'''\
"""nbgrader's configuration for this course folder (written by gmsfm-lite classroom build).

The course root is given on the command line (--CourseDirectory.root), so this
folder can be moved or copied. gmsfm-lite classroom grade also sets the kernel
(--Execute.kernel_name) and the per-cell timeout (--Execute.timeout).
"""

c = get_config()  # noqa: F821 (nbgrader defines it)

# a solution region becomes this line, indented as the "### BEGIN SOLUTION" line was
c.ClearSolutions.code_stub = {{"python": {CODE_STUB!r}}}
c.ClearSolutions.begin_solution_delimeter = {BEGIN_SOLUTION!r}
c.ClearSolutions.end_solution_delimeter = {END_SOLUTION!r}

# a slow laptop: a cell may take minutes, not nbgrader's default 30 s
c.Execute.timeout = {CELL_TIMEOUT}
'''


@dataclass(frozen=True)
class Exercise:
    """One check cell: its nbgrader ``grade_id`` and its points."""

    grade_id: str
    points: float


@dataclass
class Editions:
    """What :func:`build_editions` wrote."""

    student_dir: Path
    autograder_dir: Path
    #: graded notebooks: notebook stem (= nbgrader assignment) -> its check cells, in notebook order
    assignments: dict[str, list[Exercise]] = field(default_factory=dict)
    #: notebooks without exercise cells, copied to the student edition unchanged
    copied: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class GradeRow:
    """One row of the grades table (``exercise == TOTAL``: a student's total over every graded notebook)."""

    student: str
    notebook: str
    exercise: str
    passed: str  # "yes" / "no"; "N/M" exercises passed on a TOTAL row
    score: float
    max_score: float
    note: str = ""  # "missing": not handed in; "not graded: ...": nbgrader could not grade it

    @property
    def percent(self) -> float:
        return 100.0 * self.score / self.max_score if self.max_score else 0.0

    def as_csv(self) -> list[str]:
        return [self.student, self.notebook, self.exercise, self.passed, f"{self.score:g}", f"{self.max_score:g}",
                f"{self.percent:.1f}", self.note]


# ----------------------------------------------------------------------------- reading notebooks


def _require_nbgrader() -> None:
    if importlib.util.find_spec("nbgrader") is None:
        raise ClassroomError("nbgrader is not installed; install the classroom extra: "
                             "pip install -e \".[classroom]\" (or pip install \"nbgrader>=0.9.6\")")


def read_notebook(path: Path):
    """The notebook at ``path`` (nbformat 4), or ClassroomError naming the file when it is not one."""
    import nbformat

    try:
        nb = nbformat.read(str(path), as_version=4)
        nbformat.validate(nb)
    except OSError:
        raise
    except Exception as exc:  # JSON, nbformat's schema, an encoding: all "not a notebook"
        reason = " ".join(str(exc).split())[:200]
        raise ClassroomError(f"{path}: not a Jupyter notebook ({type(exc).__name__}: {reason})") from None
    return nb


def _nbgrader_meta(cell) -> dict:
    return cell.get("metadata", {}).get("nbgrader") or {}


def exercise_cells(nb, path: Path | str = "notebook") -> tuple[list[str], list[Exercise]]:
    """The solution cells' ids and the check cells of ``nb``; ClassroomError if a cell breaks the conventions."""
    solutions: list[str] = []
    checks: list[Exercise] = []
    seen: set[str] = set()
    for index, cell in enumerate(nb.cells):
        meta = _nbgrader_meta(cell)
        where = f"{path}: cell {index + 1}"
        text = cell.source if isinstance(cell.source, str) else "".join(cell.source)
        if not meta:
            if BEGIN_SOLUTION in text and cell.cell_type == "code":
                raise ClassroomError(f"{where} has a '{BEGIN_SOLUTION}' line but no nbgrader metadata "
                                     "(a solution cell needs \"nbgrader\": {\"solution\": true, ...})")
            continue
        grade_id = meta.get("grade_id")
        if not isinstance(grade_id, str) or not grade_id or grade_id in seen:
            raise ClassroomError(f"{where}: nbgrader cell without a unique grade_id ({grade_id!r})")
        seen.add(grade_id)
        if cell.cell_type != "code" and (meta.get("solution") or meta.get("grade")):
            raise ClassroomError(f"{where} ({grade_id}): solution and check cells must be code cells "
                                 "(written answers need grading by hand, which this classroom does not do)")
        if meta.get("grade") and meta.get("solution"):
            raise ClassroomError(f"{where} ({grade_id}): a cell is either a solution cell or a check cell, "
                                 "not both (that would need grading by hand)")
        if meta.get("solution"):
            begins = [i for i, line in enumerate(text.split("\n")) if BEGIN_SOLUTION in line]
            ends = [i for i, line in enumerate(text.split("\n")) if END_SOLUTION in line]
            if len(begins) != len(ends) or any(b >= e for b, e in zip(begins, ends)) \
                    or any(e >= b for e, b in zip(ends, begins[1:])):
                raise ClassroomError(f"{where} ({grade_id}): '{BEGIN_SOLUTION}' and '{END_SOLUTION}' lines "
                                     "must come in pairs, in that order")
            solutions.append(grade_id)
        if meta.get("grade"):
            points = meta.get("points")
            if isinstance(points, bool) or not isinstance(points, (int, float)) or not points > 0:
                raise ClassroomError(f"{where} ({grade_id}): a check cell needs \"points\" > 0, got {points!r}")
            if not meta.get("locked"):
                raise ClassroomError(f"{where} ({grade_id}): a check cell must be locked (\"locked\": true), "
                                     "or a student's edit of it would count")
            checks.append(Exercise(grade_id, float(points)))
    return solutions, checks


def _notebooks_in(folder: Path, what: str) -> list[Path]:
    if not folder.exists():
        raise ClassroomError(f"{what} {folder}: no such folder")
    if not folder.is_dir():
        raise ClassroomError(f"{what} {folder} is a file, not a folder")
    found = sorted(p for p in folder.glob("*.ipynb") if not p.name.startswith("."))
    if not found:
        raise ClassroomError(f"{what} {folder} holds no notebooks (*.ipynb)")
    return found


def default_source() -> Path:
    """The ``notebooks/`` folder of the checkout this package is installed from (an editable install)."""
    folder = Path(__file__).resolve().parent.parent / "notebooks"
    if not folder.is_dir() or not any(folder.glob("*.ipynb")):
        raise ClassroomError(f"no teaching notebooks beside the installed package ({folder} is missing; "
                             "gmsfm-lite is not installed from a checkout): pass --source FOLDER")
    return folder


# ----------------------------------------------------------------------------- running nbgrader


def _nbgrader_env(jupyter_home: Path) -> dict[str, str]:
    """The environment nbgrader runs in: this Python's ``bin`` first on PATH (nbgrader runs ``alembic`` from
    PATH), Jupyter's data path led by ``jupyter_home`` (the grader kernel), and an empty Jupyter config folder,
    so no ``jupyter_*_config``/``nbgrader_config`` of the user's home changes what is built or graded."""
    env = dict(os.environ)
    env.pop("GMSFM_STRICT_CHECKS", None)  # a student's wrong answer prints its hint, as in the student's own run
    env["PATH"] = os.pathsep.join([os.path.dirname(sys.executable), env.get("PATH", "")])
    env["JUPYTER_PATH"] = os.pathsep.join(p for p in [str(jupyter_home / "data"), env.get("JUPYTER_PATH", "")] if p)
    env["JUPYTER_CONFIG_DIR"] = str(jupyter_home / "config")
    env["PYTHONUNBUFFERED"] = "1"
    (jupyter_home / "config").mkdir(parents=True, exist_ok=True)
    return env


def _write_grader_kernel(jupyter_home: Path) -> None:
    """A kernelspec that starts this very Python (the environment that has gmsfm_lite), found first by name.

    A notebook names its kernel ``python3``; which ``python3`` kernelspec Jupyter finds depends on the
    machine (one in the user's home may start another Python). Grading names this kernel instead
    (``--Execute.kernel_name``). ``GMSFM_LITE_GRADING=1`` tells a notebook it is being graded.
    """
    folder = jupyter_home / "data" / "kernels" / GRADER_KERNEL
    folder.mkdir(parents=True, exist_ok=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": f"gmsfm-lite grader ({sys.executable})", "language": "python",
            "env": {"GMSFM_LITE_GRADING": "1"}}
    (folder / "kernel.json").write_text(json.dumps(spec, indent=1))


def _run_nbgrader(args: list[str], course: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nbgrader", *args, f"--CourseDirectory.root={course}"],
                          cwd=course, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          errors="replace")


def _nbgrader_failure(proc: subprocess.CompletedProcess) -> str:
    """nbgrader's reason, in one line: its last ERROR line that is not the generic 'see the traceback'."""
    lines = [line for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    errors = [line.split("] ", 1)[-1] for line in lines if "| ERROR]" in line or line.startswith("[ERROR")]
    errors = [e for e in errors if "see the the above traceback" not in e and "see the above traceback" not in e]
    tail = [line.strip() for line in lines if re.match(r"\s*\w*(Error|Exception)\b", line)]
    text = (tail[-1] if tail else "") or (errors[-1] if errors else "") or (lines[-1] if lines else "")
    return " ".join(text.split())[:300] or f"exit status {proc.returncode}"


# ----------------------------------------------------------------------------- the two editions


def build_editions(source_dir: str | os.PathLike | None, out_dir: str | os.PathLike, *,
                   overwrite: bool = False) -> Editions:
    """Write the student edition and the autograder of the notebooks in ``source_dir`` into ``out_dir``.

    ``out_dir/student/NN_*.ipynb``: every notebook, its solution regions replaced by
    :data:`CODE_STUB`, its check cells as they are, its outputs cleared (notebooks
    without exercise cells: copied unchanged). Hand this folder out.

    ``out_dir/autograder/``: the nbgrader course folder that :func:`grade_submissions`
    needs (``nbgrader_config.py``, ``gradebook.db``, ``source/`` and ``release/``, one
    assignment per graded notebook, named after its stem) and ``classroom.json``.
    Keep it: the check cells are put back from it when grading.

    ``source_dir``: ``None`` for :func:`default_source`. ``out_dir`` is written whole or
    not at all; an existing non-empty one only with ``overwrite`` (and only one
    gmsfm-lite wrote). ClassroomError for an unusable source.
    """
    from .export import atomic_output_dir

    _require_nbgrader()
    source = Path(source_dir) if source_dir is not None else default_source()
    notebooks = _notebooks_in(source, "source")
    plan: dict[str, list[Exercise]] = {}
    copied: list[str] = []
    for path in notebooks:
        nb = read_notebook(path)
        solutions, checks = exercise_cells(nb, path)
        if not solutions and not checks:
            copied.append(path.name)
            continue
        if "+" in path.stem or path.stem != path.stem.strip() or re.search(r"[*?\[\]]", path.stem):
            raise ClassroomError(f"{path}: a graded notebook's name must not contain '+', '*', '?', '[', ']' "
                                 "or begin or end with a space (it names the nbgrader assignment)")
        plan[path.stem] = checks
    if not plan:
        warnings.warn(f"no notebook in {source} has exercise cells: the student edition is a copy and there is "
                      "nothing to grade", GmsfmWarning)
    with atomic_output_dir(out_dir, overwrite, inputs=[source]) as tmp, \
            tempfile.TemporaryDirectory(prefix="gmsfm-classroom-") as scratch:
        course = tmp / "autograder"
        student = tmp / "student"
        student.mkdir()
        (course / "source").mkdir(parents=True)
        (course / "nbgrader_config.py").write_text(_NBGRADER_CONFIG)
        for path in notebooks:
            if path.stem in plan:
                (course / "source" / path.stem).mkdir()
                shutil.copyfile(path, course / "source" / path.stem / path.name)
        if plan:
            proc = _run_nbgrader(["generate_assignment", "*"], course, _nbgrader_env(Path(scratch)))
            if proc.returncode != 0:
                raise ClassroomError(f"nbgrader generate_assignment failed on {source}: {_nbgrader_failure(proc)}")
        for path in notebooks:
            if path.stem in plan:
                released = course / "release" / path.stem / path.name
                if not released.is_file():
                    raise ClassroomError(f"nbgrader wrote no student edition of {path}")
                shutil.copyfile(released, student / path.name)
            else:
                shutil.copyfile(path, student / path.name)
        import nbgrader

        manifest = {"format": MANIFEST_FORMAT, "version": 1, "nbgrader": nbgrader.__version__,
                    "assignments": {stem: {"notebook": f"{stem}.ipynb",
                                           "exercises": [{"grade_id": e.grade_id, "points": e.points}
                                                         for e in checks]}
                                    for stem, checks in plan.items()},
                    "not_graded": copied}
        (course / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    out = Path(out_dir)
    return Editions(out / "student", out / "autograder", plan, copied)


def read_autograder(autograder_dir: str | os.PathLike) -> dict[str, list[Exercise]]:
    """The graded notebooks of an autograder folder (stem -> check cells); ClassroomError if it is not one."""
    folder = Path(autograder_dir)
    hint = ("give the autograder/ folder that 'gmsfm-lite classroom build OUT' wrote (OUT/autograder)")
    if not folder.is_dir():
        raise ClassroomError(f"autograder {folder}: no such folder; {hint}")
    manifest_path = folder / MANIFEST
    if not manifest_path.is_file():
        extra = f" (did you mean {folder / 'autograder'}?)" if (folder / "autograder" / MANIFEST).is_file() else ""
        raise ClassroomError(f"{folder} is not an autograder folder: it has no {MANIFEST}{extra}; {hint}")
    try:
        manifest = json.loads(manifest_path.read_text())
        if manifest.get("format") != MANIFEST_FORMAT:
            raise ValueError("wrong format")
        assignments = {stem: [Exercise(str(e["grade_id"]), float(e["points"])) for e in entry["exercises"]]
                       for stem, entry in manifest["assignments"].items()}
    except (ValueError, KeyError, TypeError, AttributeError):
        raise ClassroomError(f"{manifest_path}: not a gmsfm-lite classroom manifest; {hint}") from None
    if not assignments:
        raise ClassroomError(f"autograder {folder} has no graded notebooks (its source had no exercise cells)")
    for name in ("gradebook.db", "nbgrader_config.py"):
        if not (folder / name).is_file():
            raise ClassroomError(f"{folder} is not a complete autograder folder: {name} is missing; {hint}")
    for stem in assignments:
        if not (folder / "source" / stem / f"{stem}.ipynb").is_file():
            raise ClassroomError(f"{folder} is not a complete autograder folder: source/{stem}/{stem}.ipynb "
                                 f"is missing; {hint}")
    return assignments


# ----------------------------------------------------------------------------- grading


def find_submissions(submissions_dir: str | os.PathLike, assignments: Iterable[str]) -> dict[str, dict[str, Path]]:
    """``SUBMISSIONS/<student>/<notebook>.ipynb`` as {student: {notebook stem: path}}, sorted by student.

    ClassroomError for a missing folder, loose notebooks (not in a student's folder), a
    file that is not a notebook, or no notebook at all; a notebook that is not one of the
    graded ones is left out with a warning.
    """
    folder = Path(submissions_dir)
    if not folder.exists():
        raise ClassroomError(f"submissions {folder}: no such folder")
    if not folder.is_dir():
        raise ClassroomError(f"submissions {folder} is a file; give the folder holding one folder per student")
    loose = sorted(p.name for p in folder.glob("*.ipynb"))
    if loose:
        raise ClassroomError(f"submissions {folder} holds notebooks directly ({loose[0]}); lay them out as "
                             f"{folder}/<student>/<notebook>.ipynb, one folder per student")
    known = set(assignments)
    found: dict[str, dict[str, Path]] = {}
    for student_dir in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        mine: dict[str, Path] = {}
        for path in sorted(student_dir.glob("*.ipynb")):
            read_notebook(path)  # refuse a broken file before any grading
            if path.stem in known:
                mine[path.stem] = path
            else:
                warnings.warn(f"{path}: not one of the graded notebooks ({', '.join(sorted(known))}); left out",
                              GmsfmWarning)
        found[student_dir.name] = mine
    if not any(found.values()):
        raise ClassroomError(f"submissions {folder} holds no graded notebooks: expected "
                             f"{folder}/<student>/<notebook>.ipynb with a notebook among {', '.join(sorted(known))}")
    return found


def _check_csv_output(out_csv: Path, overwrite: bool) -> None:
    from .errors import OutputExistsError, OutputPathError
    from .export import check_output_name, check_writable_parent

    check_output_name(out_csv)
    if out_csv.suffix.lower() != ".csv":
        raise ClassroomError(f"--out must name a .csv file, got {out_csv}")
    check_writable_parent(out_csv)
    if out_csv.is_dir():
        raise OutputPathError(f"output file {out_csv} is a folder")
    if out_csv.exists():
        if not overwrite:
            raise OutputExistsError(f"{out_csv} exists; pass --overwrite to replace it")
        try:
            with open(out_csv, newline="", encoding="utf-8") as handle:
                header = next(csv.reader(handle), None)
        except (UnicodeDecodeError, csv.Error):
            header = None
        if header != list(CSV_COLUMNS):
            raise OutputPathError(f"{out_csv} is not a gmsfm-lite grades table; --overwrite replaces only those, "
                                  "so remove it yourself or name another file")


def grade_submissions(submissions_dir: str | os.PathLike, autograder_dir: str | os.PathLike,
                      out_csv: str | os.PathLike, *, cell_timeout: int = CELL_TIMEOUT, overwrite: bool = False,
                      progress: bool = True) -> list[GradeRow]:
    """Grade ``SUBMISSIONS/<student>/<notebook>.ipynb`` with the autograder; write the table ``out_csv``.

    Each handed-in notebook runs top to bottom through ``nbgrader autograde`` (check
    cells restored from the source first; at most ``cell_timeout`` seconds a cell; the
    kernel is this Python) in a copy of the autograder inside a temporary folder, so
    the autograder itself is never changed and every run starts from scratch. Each check
    cell's score comes from the gradebook. The graded notebooks are those at least one
    student handed in; a student who did not hand one in gets 0 for its exercises
    (note ``missing``); one nbgrader could not grade gets 0 (note ``not graded: ...``).

    Returns the rows written: one per (student, notebook, exercise), then one
    ``TOTAL`` row per student. The CSV appears whole or not at all; an existing one
    is replaced only with ``overwrite`` (and only a grades table).
    """
    from tqdm.auto import tqdm

    from .export import output_claim

    _require_nbgrader()
    assignments = read_autograder(autograder_dir)
    out_csv = Path(out_csv)
    _check_csv_output(out_csv, overwrite)
    submissions = find_submissions(submissions_dir, assignments)
    graded = [stem for stem in assignments if any(stem in mine for mine in submissions.values())]
    with output_claim(out_csv), tempfile.TemporaryDirectory(prefix="gmsfm-grading-") as scratch:
        _check_csv_output(out_csv, overwrite)  # again, now that the claim is held
        work = Path(scratch)
        course = work / "course"
        shutil.copytree(autograder_dir, course, ignore=shutil.ignore_patterns(
            "submitted", "autograded", "feedback", ".ipynb_checkpoints"))
        _write_grader_kernel(work / "jupyter")
        env = _nbgrader_env(work / "jupyter")
        # nbgrader's student ids: s001, s002, ... (a folder name may hold spaces or glob characters)
        ids = {student: f"s{i + 1:03d}" for i, student in enumerate(submissions)}
        failures: dict[tuple[str, str], str] = {}
        jobs = [(student, stem) for student, mine in submissions.items() for stem in graded if stem in mine]
        for student, stem in tqdm(jobs, desc="grading", unit="notebook", disable=not progress):
            target = course / "submitted" / ids[student] / stem
            target.mkdir(parents=True)
            shutil.copyfile(submissions[student][stem], target / f"{stem}.ipynb")
            proc = _run_nbgrader(["autograde", stem, f"--student={ids[student]}",
                                  f"--Execute.timeout={int(cell_timeout)}",
                                  f"--Execute.kernel_name={GRADER_KERNEL}"], course, env)
            if proc.returncode != 0:
                failures[(student, stem)] = _nbgrader_failure(proc)
        rows = _read_grades(course, assignments, graded, submissions, ids, failures)
        _write_csv(rows, out_csv)
    return rows


def _read_grades(course: Path, assignments: dict[str, list[Exercise]], graded: list[str],
                 submissions: dict[str, dict[str, Path]], ids: dict[str, str],
                 failures: dict[tuple[str, str], str]) -> list[GradeRow]:
    from nbgrader.api import Gradebook, MissingEntry

    rows: list[GradeRow] = []
    totals: list[GradeRow] = []
    with Gradebook(f"sqlite:///{course / 'gradebook.db'}") as gb:
        for student in submissions:
            mine: list[GradeRow] = []
            for stem in graded:
                note = "missing" if stem not in submissions[student] else ""
                if (student, stem) in failures:
                    note = f"not graded: {failures[(student, stem)]}"
                review = "" if note else _review_note(submissions[student][stem], course / "source" / stem /
                                                      f"{stem}.ipynb")
                for exercise in assignments[stem]:
                    score, cell_note = 0.0, note or review
                    if not note:
                        try:
                            grade = gb.find_grade(exercise.grade_id, stem, stem, ids[student])
                            if grade.auto_score is None and grade.manual_score is None:
                                cell_note = "not graded: the check cell is missing from the submission"
                            else:
                                score = float(grade.score)
                        except MissingEntry:
                            cell_note = "not graded: no grade in the gradebook"
                    passed = "yes" if score >= exercise.points else "no"
                    mine.append(GradeRow(student, stem, exercise.grade_id, passed, score, exercise.points,
                                         cell_note))
            rows += mine
            totals.append(GradeRow(student, "", TOTAL, f"{sum(r.passed == 'yes' for r in mine)}/{len(mine)}",
                                   sum(r.score for r in mine), sum(r.max_score for r in mine)))
    return rows + totals


#: what a student's own code has no need to touch: the streams a check reports on, the checks themselves
_SUSPICIOUS = re.compile(r"\bsys\s*\.\s*(stderr|stdout|__stderr__|__stdout__)\b|redirect_std(err|out)|"
                         r"\bbuiltins\b|\bcheck\s*=(?!=)|setattr\s*\(|\bsys\s*\.\s*modules\b")


def _review_note(submitted: Path, source: Path) -> str:
    """``review: ...`` when the code a student wrote touches what the checks rely on, else "".

    nbgrader runs the student's code in the kernel the checks run in, so code that rebinds
    ``sys.stderr`` or replaces a check function could turn a failure into a pass; nbgrader does
    not guard against that. This only flags it for the teacher (the score is left as graded):
    the cells looked at are the code cells that are not in the source notebook as they are.
    """
    import nbformat

    try:
        given = {c.source for c in nbformat.read(str(source), as_version=4).cells}
        cells = nbformat.read(str(submitted), as_version=4).cells
    except Exception:  # read before; a failure here is no reason to stop the table
        return ""
    found = sorted({m.group(0).replace(" ", "") for c in cells if c.cell_type == "code" and c.source not in given
                    and not _nbgrader_meta(c).get("locked") for m in _SUSPICIOUS.finditer(c.source)})
    return f"review: the student's code uses {', '.join(found)}" if found else ""


def _write_csv(rows: list[GradeRow], out_csv: Path) -> None:
    """Write the table beside ``out_csv`` first, then rename it into place: never half a table."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerows(row.as_csv() for row in rows)
    tmp = out_csv.parent / f".{out_csv.name}.tmp-{os.getpid()}"
    try:
        tmp.write_text(buffer.getvalue(), encoding="utf-8")
        os.replace(tmp, out_csv)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def summary_table(rows: list[GradeRow]) -> str:
    """A short text table: one line per student, the percent of each graded notebook and the total."""
    students = list(dict.fromkeys(r.student for r in rows))
    notebooks = list(dict.fromkeys(r.notebook for r in rows if r.exercise != TOTAL))
    cells: dict[tuple[str, str], list[GradeRow]] = {}
    for r in rows:
        if r.exercise != TOTAL:
            cells.setdefault((r.student, r.notebook), []).append(r)
    header = ["student", *[nb[:2] if re.match(r"\d\d_", nb) else nb for nb in notebooks], "total"]
    lines = [header]
    for student in students:
        line = [student]
        for nb in notebooks:
            mine = cells.get((student, nb), [])
            if mine and all(r.note == "missing" for r in mine):
                line.append("missing")
            elif mine and all(r.note.startswith("not graded") for r in mine):
                line.append("not graded")
            else:
                score, top = sum(r.score for r in mine), sum(r.max_score for r in mine)
                flag = " review" if any(r.note.startswith("review") for r in mine) else ""
                line.append(f"{100 * score / top:.0f}%{flag}" if top else "-")
        total = next(r for r in rows if r.student == student and r.exercise == TOTAL)
        line.append(f"{total.percent:.0f}%")
        lines.append(line)
    widths = [max(len(str(line[i])) for line in lines) for i in range(len(header))]
    return "\n".join("  ".join(str(v).ljust(w) if i == 0 else str(v).rjust(w)
                               for i, (v, w) in enumerate(zip(line, widths))) for line in lines)
