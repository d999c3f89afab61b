"""The ``classroom`` commands: a student edition and an autograder from the notebooks, and grading.

``gmsfm_lite.cli.build_parser`` adds them with ``cli_classroom.add_commands(sub)``::

    gmsfm-lite classroom build OUT [--source notebooks/] [--overwrite]
    gmsfm-lite classroom grade SUBMISSIONS --autograder OUT/autograder --out grades.csv
                               [--cell-timeout 600] [--overwrite] [--quiet]

``docs/classroom.md`` explains the conventions and the workflow; the work is done in
:mod:`gmsfm_lite.classroom` (on top of nbgrader).
"""

from __future__ import annotations

from .cli_args import number, say


def _cmd_build(args) -> int:
    from .classroom import build_editions, default_source

    source = args.source if args.source is not None else default_source()
    editions = build_editions(source, args.out, overwrite=args.overwrite)
    n_ex = sum(len(v) for v in editions.assignments.values())
    say(f"student edition: {editions.student_dir}/ ({len(editions.assignments) + len(editions.copied)} notebooks, "
        f"{n_ex} exercises in {len(editions.assignments)}) -- hand this folder out")
    say(f"autograder:      {editions.autograder_dir}/ -- keep it; grade with "
        f"gmsfm-lite classroom grade SUBMISSIONS --autograder {editions.autograder_dir} --out grades.csv")
    for stem, checks in editions.assignments.items():
        say(f"  {stem}: {len(checks)} exercise(s), {sum(e.points for e in checks):g} point(s)")
    for name in editions.copied:
        say(f"  {name}: no exercises, copied unchanged")
    return 0


def _cmd_grade(args) -> int:
    from .classroom import grade_submissions, summary_table

    rows = grade_submissions(args.submissions, args.autograder, args.out, cell_timeout=args.cell_timeout,
                             overwrite=args.overwrite, progress=not args.quiet)
    say(summary_table(rows))
    say(f"-> {args.out} (one row per student and exercise, and a TOTAL row per student)")
    return 0


def add_commands(sub) -> None:
    """Add ``classroom build`` and ``classroom grade`` to the command line's sub-commands."""
    p = sub.add_parser("classroom", help="student edition, autograder and grading of the notebooks' exercises "
                                         "(nbgrader; docs/classroom.md)")
    commands = p.add_subparsers(dest="classroom_command", required=True)

    b = commands.add_parser("build", help="write OUT/student/ (hand out) and OUT/autograder/ (keep) from the "
                                          "teaching notebooks")
    b.add_argument("out", metavar="OUT", help="output folder (student/, autograder/)")
    b.add_argument("--source", help="folder of the teaching notebooks (default: notebooks/ of this checkout)")
    b.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder gmsfm-lite wrote")
    b.set_defaults(func=_cmd_build)

    g = commands.add_parser("grade", help="grade SUBMISSIONS/<student>/<notebook>.ipynb into one CSV table")
    g.add_argument("submissions", metavar="SUBMISSIONS", help="folder with one folder of notebooks per student")
    g.add_argument("--autograder", required=True, help="the autograder/ folder 'classroom build' wrote")
    g.add_argument("--out", required=True, help="the grades table to write (.csv)")
    g.add_argument("--cell-timeout", type=number(int, 1), default=600,
                   help="seconds a cell may run before it counts as failed (default 600)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing grades table")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=_cmd_grade)
