"""The notebook policy (notebooks/README.md), checked on every notebook in notebooks/.

nbval runs the notebooks themselves (pytest's testpaths include notebooks/); these tests
check how they are stored and written: no stored outputs, learning goals first, at least
one widget panel built by ``gmsfm_lite.widgets.panel`` from a ``gmsfm_lite.widgets``
callback (never a bare ``ipywidgets.interactive``, which shows no result in a browser), at
least one self-check, no ``sys.path`` tricks, and every ``gmsfm_lite.widgets`` name they
use exists. ``tests/test_browser.py`` runs them in JupyterLab.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import nbformat
import pytest

import gmsfm_lite.widgets

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
PATHS = sorted(NOTEBOOKS.glob("*.ipynb"))


def test_there_are_notebooks():
    assert len(PATHS) >= 3


def read(path: Path):
    return nbformat.read(path, as_version=4)


def code_cells(nb):
    return [c for c in nb.cells if c.cell_type == "code"]


def python_source(cell_source: str) -> str:
    """A cell's source as plain Python (IPython magics turned into calls, as the kernel does)."""
    try:
        from IPython.core.inputtransformer2 import TransformerManager
    except ImportError:  # pragma: no cover - IPython comes with ipykernel
        return "\n".join("" if line.lstrip().startswith(("%", "!")) else line for line in cell_source.splitlines())
    return TransformerManager().transform_cell(cell_source)


def trees(nb):
    return [ast.parse(python_source(c.source)) for c in code_cells(nb)]


def _call_name(call: ast.Call) -> str | None:
    f = call.func
    return f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)


def widgets_names_used(nb) -> tuple[set[str], list[ast.Call], set[str], dict[str, str]]:
    """Names looked up on gmsfm_lite.widgets (by alias or by from-import), and the panel(...) / interactive(...) calls."""
    aliases: set[str] = set()  # local names bound to the module
    imported: dict[str, str] = {}  # local name -> attribute of the module
    used: set[str] = set()
    calls: list[ast.Call] = []
    parsed = trees(nb)
    for tree in parsed:
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name == "gmsfm_lite.widgets" and a.asname:
                        aliases.add(a.asname)
            elif isinstance(node, ast.ImportFrom) and node.module == "gmsfm_lite":
                for a in node.names:
                    if a.name == "widgets":
                        aliases.add(a.asname or "widgets")
            elif isinstance(node, ast.ImportFrom) and node.module == "gmsfm_lite.widgets":
                for a in node.names:
                    imported[a.asname or a.name] = a.name
                    used.add(a.name)
    for tree in parsed:
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                used.add(node.attr)
            if isinstance(node, ast.Call):
                if _call_name(node) in ("interactive", "panel"):
                    calls.append(node)
    return used, calls, aliases, imported


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_notebook_is_valid_and_stored_without_outputs(path):
    nb = read(path)
    nbformat.validate(nb)
    stale = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.outputs or c.execution_count is not None)]
    assert not stale, (f"{path.name}: cells {stale} hold outputs or execution counts; strip them before committing "
                       f"(notebooks/README.md: jupyter nbconvert --clear-output --inplace {path.name})")
    assert "widgets" not in nb.metadata, (f"{path.name} stores widget state in its metadata: delete "
                                          f"metadata.widgets (notebooks/README.md)")


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_notebook_starts_with_learning_goals(path):
    first = read(path).cells[0]
    assert first.cell_type == "markdown" and first.source.lstrip().startswith("#"), "first cell: a markdown title"
    assert re.search(r"learning goals", first.source, re.IGNORECASE), "first cell must state the learning goals"


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_notebook_runs_headless_safely(path):
    nb = read(path)
    sources = [c.source for c in code_cells(nb)]
    everything = "\n".join(sources)
    assert "sys.path" not in everything, "no sys.path manipulation: the package is installed (pip install -e .)"
    assert "interact_manual" not in everything, "interact_manual never runs headless (CI)"
    assert "%matplotlib widget" not in everything and "%matplotlib ipympl" not in everything
    assert "%matplotlib inline" in everything
    assert any(re.search(r"\bassert\b", s) for s in sources), "at least one self-check (assert) cell"


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_notebook_panels_use_existing_widgets_callbacks(path):
    nb = read(path)
    used, calls, aliases, imported = widgets_names_used(nb)
    assert calls, "at least one gw.panel(...) panel"
    missing = sorted(n for n in used if not hasattr(gmsfm_lite.widgets, n))
    assert not missing, f"{path.name} uses gmsfm_lite.widgets names that do not exist: {missing}"
    bare = [ast.unparse(c)[:60] for c in calls if _call_name(c) == "interactive"]
    assert not bare, (f"{path.name}: ipywidgets.interactive shows no result in JupyterLab (no auto_display); "
                      f"build panels with gmsfm_lite.widgets.panel: {bare}")
    for call in calls:
        assert call.args, "panel(callback, ...) needs the callback as first argument"
        f = call.args[0]
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in aliases:
            name = f.attr
        elif isinstance(f, ast.Name) and f.id in imported:
            name = imported[f.id]
        else:
            raise AssertionError(f"{path.name}: a panel's callback must be a gmsfm_lite.widgets function, got "
                                 f"{ast.unparse(f)}")
        assert callable(getattr(gmsfm_lite.widgets, name))


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_notebook_is_listed_in_the_series_readme(path):
    readme = (NOTEBOOKS / "README.md").read_text()
    assert path.name in readme, f"notebooks/README.md does not list {path.name}"


def test_the_policy_checks_catch_what_they_should(tmp_path):
    """The checks above on a notebook that breaks every rule."""
    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_code_cell("import sys; sys.path.insert(0, '..')"),
        nbformat.v4.new_code_cell("from gmsfm_lite import widgets as gw\nfrom ipywidgets import interactive\n"
                                  "gw.panel(gw.no_such_panel, x=(0, 1))\ninteractive(print, x=(0, 1))"),
    ])
    nb.cells[1].outputs = [nbformat.v4.new_output("stream", text="stale")]
    used, calls, aliases, _ = widgets_names_used(nb)
    assert "no_such_panel" in used and not hasattr(gmsfm_lite.widgets, "no_such_panel")
    assert len(calls) == 2 and aliases == {"gw"}
    assert [_call_name(c) for c in calls] == ["panel", "interactive"]  # the bare interactive is what the check refuses
    assert nb.cells[1].outputs
    assert nb.cells[0].cell_type != "markdown"


# ----------------------------------------------------------------------------- numbers in prose

#: Numbers with a unit that markdown may state because no cell measures them: paper quotes, parameters
#: and budgets, definitions. A measured value belongs in a cell's output, never typed into the text.
PROSE_NUMBERS_ALLOWED = {
    "45 s": "every notebook's time budget",
    "2 px": "GVP's F-RANSAC threshold / the front end's triangulation tolerance (parameters)",
    "1 px": "the front end's E-RANSAC threshold (parameter)",
    "5 %": "GVP's transfer tolerance (parameter)",
    "0.5 px": "COLMAP's corner-origin pixel convention",
    "15 px": "the clip of figures.reprojection_arrows (a drawing parameter)",
    "10×": "the arrows' gain (a drawing parameter)",
    "0.2 ×": "the focal's learning-rate factor (parameter)",
    "1.2 ×": "the front end's focal guess (parameter)",
    "3 px": "a knob value an exercise asks for",
    "360°": "a full orbit",
    "1°": "AUC's 1° bins; the front end's smallest triangulation angle (parameter)",
    "5°": "AUC@5's threshold (the paper's)",
    "45°": "a common default field of view; the pair-kind boundary of notebook 07 (parameters)",
    "99 %": "what e^j < 0.01 would mean (the paper's δ restated)",
    "1 %": "the paper's δ = 0.01 restated",
    "100 %": "the SfM rate's maximum",
    "97 %": "the paper's Table 1 SfM rate",
    "0.474°": "the paper's Table 2 (Ours, GVP)",
    "0.479°": "the paper's Table 2 (Random, GVP)",
    "0.005°": "the gap between the paper's two Table 2 rows",
    "480 px": "notebook 07's working size (parameter)",
    "640 px": "the CLI's working size (parameter)",
}
_UNIT = r"(?:°|%|px\b|ms\b|s\b|min\b|×(?!\s?\d))"  # "1296 × 1936" is a size, "4.7×" a factor
_PROSE_NUMBER = re.compile(r"(?:\b(?:about|around|roughly)\s+|[≈~]\s*)\d[\d,]*(?:\.\d+)?(?:\s?" + _UNIT + ")?"
                           r"|(?<![\w.])\d[\d,]*(?:\.\d+)?(?:\s?[–-]\s?\d[\d,]*(?:\.\d+)?)?\s?" + _UNIT)


def prose_numbers(markdown: str) -> list[str]:
    """Measured-looking numbers in markdown, outside math (``$...$``), code spans and link targets.

    A number counts when it has a unit (°, %, px, s, ms, min, a factor ×) or follows "about", "~" or "≈".
    """
    text = re.sub(r"\$\$.*?\$\$", " ", markdown, flags=re.S)
    text = re.sub(r"\$[^$]*\$", " ", text)
    text = re.sub(r"```.*?```", " ", text, flags=re.S)
    text = re.sub(r"`[^`]*`", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    return [" ".join(m.group(0).split()) for m in _PROSE_NUMBER.finditer(text)]


def test_prose_numbers_finds_what_it_should():
    found = prose_numbers("RRE about 0.78 and 66.0°, 3 px, 4.7×, ~3.8 px, 55–76 s; not $e = 0.5$, `lr 0.01`, 1296 × 1936, "
                          "Sec. 3.2, 1,000")
    assert found == ["about 0.78", "66.0°", "3 px", "4.7×", "~3.8 px", "55–76 s"]


@pytest.mark.parametrize("path", PATHS, ids=[p.name for p in PATHS])
def test_no_hand_typed_measurement_in_the_prose(path):
    """Every number the text relies on is printed by a cell; markdown keeps only quotes, parameters, budgets."""
    typed = [(i, n) for i, c in enumerate(read(path).cells, 1) if c.cell_type == "markdown"
             for n in prose_numbers(c.source) if n not in PROSE_NUMBERS_ALLOWED]
    assert not typed, (f"{path.name}: numbers typed into markdown (cell, number): {typed}. Print them from a cell, "
                       f"or, for a paper quote or a parameter, add them to PROSE_NUMBERS_ALLOWED with the reason")


def _sections(path: Path) -> list[str]:
    """The top-level section of every cell (counted from 1): "0" for the title, "N" under "## N.", "Try this"."""
    current, out = "0", []
    for cell in read(path).cells:
        first = cell.source.lstrip().split("\n", 1)[0] if cell.cell_type == "markdown" else ""
        heading = re.match(r"## (\d+)\.|## (Try this)", first)
        if heading:
            current = heading.group(1) or heading.group(2)
        out.append(current)
    return out


def _cited(where: str) -> dict[str, set[str]]:
    """Notebook id -> the sections the "where" text cites for it, in order of first mention."""
    cited: dict[str, set[str]] = {}
    current = None
    for token in re.finditer(r"\b(0[1-9])\b(?= §| \*Try this\*)|§(\d+)|\*(Try this)\*", where):
        if token.group(1):
            current = token.group(1)
            cited.setdefault(current, set())
        elif current is not None:
            cited[current].add(token.group(2) or token.group(3))
    return cited


def _cell_numbers(spec: str) -> list[int]:
    out = []
    for item in spec.split(","):
        first, _, last = item.strip().partition("–")
        out += list(range(int(first), int(last or first) + 1))
    return out


def test_the_series_readme_cites_cells_in_the_sections_it_names():
    # notebooks/README.md, "Where each equation and parameter appears": each cell number must lie in a
    # section the row names for that notebook (cells are added over time; this catches stale numbers)
    readme = (NOTEBOOKS / "README.md").read_text()
    table = readme[readme.index("## Where each equation and parameter appears"):]
    sections = {p.name[:2]: _sections(p) for p in PATHS}
    checked, wrong = 0, []
    for line in table.splitlines():
        cols = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cols) != 4 or not re.match(r"^[\d–,;: ]+$", cols[3]) or not re.search(r"\d", cols[3]):
            continue
        cited = _cited(cols[2])
        parts = [p.strip() for p in cols[3].split(";")]
        if all(re.match(r"\d\d:", p) for p in parts):
            cells = {p[:2]: _cell_numbers(p[3:]) for p in parts}
        else:  # bare numbers: one group per notebook, in the order the "where" text names them
            assert len(parts) == len(cited), f"row {cols[0]!r}: {len(parts)} cell groups for {len(cited)} notebooks"
            cells = dict(zip(cited, (_cell_numbers(p) for p in parts)))
        for nb, numbers in cells.items():
            for k in numbers:
                checked += 1
                where = sections[nb][k - 1] if k <= len(sections[nb]) else "none (past the end)"
                if where not in cited.get(nb, set()):
                    wrong.append(f"{cols[0]}: {nb} cell {k} is in section {where}, "
                                 f"the row names {sorted(cited.get(nb, []))}")
    assert checked > 100
    assert not wrong, "notebooks/README.md cites cells outside the sections it names:\n" + "\n".join(wrong)


def test_a_panel_runs_headless_without_echoes_on_the_shell_channel(monkeypatch):
    """A panel cell under nbclient (``jupyter nbconvert --execute``) never makes it send on the shell channel.

    nbclient stands in for a front end: output displayed inside an Output widget's context is echoed
    back to the kernel on the shell channel while nbclient waits there for the cell's reply, and now
    and then that reply was never seen (notebooks 02 and 07 hung with the kernel idle, at a panel
    cell). ``gmsfm_lite.widgets.panel`` writes its output into the widget's state instead.
    """
    import json

    nbclient = pytest.importorskip("nbclient")
    from nbclient.output_widget import OutputWidget

    echoed = []
    send = OutputWidget.send
    monkeypatch.setattr(OutputWidget, "send", lambda self, *a, **k: (echoed.append(self.comm_id), send(self, *a, **k)))
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "from gmsfm_lite import widgets as gw\n"
        "p = gw.panel(lambda x: gw.PanelResult(numbers={'x': x}, table=f'x = {x}'), x=(0, 10))\n"
        "p.kwargs_widgets[0].value = 7\n"
        "p")])
    client = nbclient.NotebookClient(nb, timeout=600, startup_timeout=300, kernel_name="python3")
    client.execute()
    shown = [json.dumps(state["outputs"]) for state in client.widget_state.values() if state.get("outputs")]
    assert any("called with: x = 7" in text for text in shown), shown   # the panel still shows its result
    assert echoed == [], f"nbclient echoed {len(echoed)} outputs of an Output widget back on the shell channel"
