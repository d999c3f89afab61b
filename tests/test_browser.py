"""Every notebook panel in a real JupyterLab, driven by headless Chromium.

nbval executes the notebooks without a front end, so it cannot see whether a panel
shows anything at all. This test does what a student does: it starts JupyterLab on
127.0.0.1 (a free port, a token) over the student edition of ``notebooks/`` (``gmsfm_lite.classroom``:
every exercise's solution a stub, every other cell as it is), opens each
notebook in Debian's Chromium (driven by selenium through the system chromedriver;
nothing is downloaded), runs all cells, and then, for every panel:

* no error output anywhere in the notebook, every code cell ran, and every exercise's check says
  "not implemented yet" (the student edition runs to the end with its stubs);
* the panel's output area holds an image and the line "called with: ..." naming the
  values the callback received (``gmsfm_lite.widgets.panel``);
* every knob's readout equals that value, and the paper's defaults are what both show;
* after one slider moves by one keyboard step, the image and the values change, and
  the readouts still equal what the callback received;
* every 3D viewer (``gmsfm_lite.scene3d.show_scene``: an iframe holding trimesh's
  three.js page) draws into a canvas, and the browser's console shows no error.

It also does with the student edition of notebook 01 (``gmsfm_lite.classroom``) what a student does with
an exercise: run the cells up to the first check ("not implemented yet"), type an answer in place of the
stub ("✓"), then a classic mistake (its hint), and save.

It times each redraw (key press to new image; reported, not asserted: that the panels of 01, 04, 06 and 07
only redraw is counted in ``tests/test_widgets.py``) and saves a screenshot of each panel
before and after and of each 3D viewer, plus ``report.md`` with the latencies, to ``out/browser/`` (or
``$GMSFM_BROWSER_OUT``). Run it alone with ``.venv/bin/python -m pytest tests/test_browser.py -s -n 0``; in the whole
suite it runs beside the other tests, on one xdist worker.

A slow machine is not a broken notebook: the kernel's state is read from JupyterLab's own REST API
(``/api/sessions``), never from status-bar text that differs between JupyterLab versions; every wait is
scaled by ``$GMSFM_BROWSER_TIMEOUT_SCALE`` (default 3) and says, when it runs out, what it waited for, how
long, and the machine's load. The news and update pop-ups are off (settings overrides and server options),
so nothing covers the page.
It skips, saying so, where Chromium, chromedriver, selenium or JupyterLab is missing;
``.ci/run`` installs the first two (Debian's ``chromium`` and ``chromium-driver``).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
OUT = Path(os.environ.get("GMSFM_BROWSER_OUT", REPO / "out" / "browser"))

#: The paper's values (notebooks/README.md): a panel with a knob of this name must start there.
PAPER_DEFAULTS = {"conf_threshold": 1000.0, "louvain_resolution": 1.0, "spring_k": 0.8,
                  "separation_threshold": 1.5, "k": 5.0, "l": 10.0, "delta": 0.01, "threshold": 5.0}
#: The knob each panel moves (by notebook stem and panel index); otherwise its first slider.
MOVED_KNOB = {("07_real_images", 0): "view_j"}  # moving view_i onto view_j would pick one view twice
RUN_ALL_TIMEOUT_S = 420
REDRAW_TIMEOUT_S = 180
#: Every wait below is its base time times this factor (a loaded machine needs more; a hang still ends).
TIMEOUT_SCALE_ENV = "GMSFM_BROWSER_TIMEOUT_SCALE"


def _timeout_scale() -> float:
    raw = os.environ.get(TIMEOUT_SCALE_ENV, "3")
    try:
        scale = float(raw)
    except ValueError:
        scale = math.nan
    if not (math.isfinite(scale) and scale > 0):
        raise pytest.UsageError(f"{TIMEOUT_SCALE_ENV}={raw!r}: must be a number > 0 (the factor on every wait)")
    return scale


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.1f} (5 min: {five:.1f}) on {_cores()} cores"


def _contention() -> float:
    """How many runnable tasks share each core (the 1-minute load average per core), at least 1."""
    return max(1.0, os.getloadavg()[0] / _cores())



#: An IPython traceback as JupyterLab renders it (errors and stderr share one mime type there).
TRACEBACK = re.compile(r"^-{20,}\s*\n\s*\w+(Error|Exception|Interrupt|Exit)\b|Traceback \(most recent call last\)",
                       re.MULTILINE)

_REPORT: list[dict] = []


def _missing() -> str | None:
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        return (f"no Chromium/chromedriver at {CHROMIUM} / {CHROMEDRIVER}: "
                "apt-get install chromium chromium-driver (.ci/run does)")
    for module in ("selenium", "jupyterlab"):
        try:
            __import__(module)
        except ImportError:
            return f"{module} is not installed: pip install -e '.[dev]'"
    return None


pytestmark = pytest.mark.skipif(_missing() is not None, reason=f"browser test skipped: {_missing()}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _api(base: str, token: str, path: str, method: str = "GET", body=None):
    headers = {"Authorization": f"token {token}"}
    data = None
    if body is not None:
        data, headers["Content-Type"] = json.dumps(body).encode(), "application/json"
    request = urllib.request.Request(f"{base}{path}", data=data, method=method, headers=headers)
    with urllib.request.urlopen(request, timeout=10) as reply:
        answer = reply.read()
    return json.loads(answer) if answer else None


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """A JupyterLab server over a copy of notebooks/: (base URL, token)."""
    from jupyterlab.commands import get_app_dir

    from gmsfm_lite.classroom import build_editions

    root = tmp_path_factory.mktemp("lab")
    work = root / "notebooks"
    # The student edition (gmsfm_lite.classroom): the teaching notebooks with every solution a stub. It holds every
    # other cell of the teaching notebooks unchanged (tests/test_student_edition.py), so the panels below are the
    # teaching notebooks' panels, and Run All shows the student edition running to the end with its stubs.
    build_editions(REPO / "notebooks", root / "class")
    shutil.copytree(root / "class" / "student", work)
    for extra in (REPO / "notebooks").iterdir():  # README and anything else the folder holds
        if not (work / extra.name).exists():
            (shutil.copytree if extra.is_dir() else shutil.copyfile)(extra, work / extra.name)
    # Every cell in the DOM (the default windowing attaches only visible ones), the notebook's kernel started
    # without asking, and no news, update check or toast pop-up (JupyterLab 4 asks about news in a toast that
    # covers the page's corner). Set twice: as user settings, and as the defaults of an application settings
    # folder's overrides.json (a copy of the installed one), which every JupyterLab 4 reads at start.
    wanted = {"@jupyterlab/notebook-extension:tracker": {"windowingMode": "none", "autoStartDefaultKernel": True},
              "@jupyterlab/apputils-extension:notification": {"fetchNews": "false", "checkForUpdates": False,
                                                              "doNotDisturbMode": True}}
    for plugin, values in wanted.items():
        package, name = plugin.split(":")
        (root / "settings" / package).mkdir(parents=True, exist_ok=True)
        (root / "settings" / package / f"{name}.jupyterlab-settings").write_text(json.dumps(values))
    app_settings, installed = root / "app-settings", Path(get_app_dir()) / "settings"
    if installed.is_dir():
        shutil.copytree(installed, app_settings)
    app_settings.mkdir(exist_ok=True)
    overrides = app_settings / "overrides.json"
    merged = json.loads(overrides.read_text()) if overrides.exists() else {}
    for plugin, values in wanted.items():
        merged.setdefault(plugin, {}).update(values)
    overrides.write_text(json.dumps(merged))
    port, token = _free_port(), os.urandom(12).hex()
    env = dict(os.environ, JUPYTERLAB_SETTINGS_DIR=str(root / "settings"),
               JUPYTERLAB_WORKSPACES_DIR=str(root / "workspaces"), JUPYTER_RUNTIME_DIR=str(root / "runtime"))
    env.pop("GMSFM_STRICT_CHECKS", None)  # as a student's JupyterLab: a wrong answer prints its hint, raises nothing
    log = open(root / "server.log", "w")
    server = subprocess.Popen(
        [sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", f"--port={port}",
         "--ServerApp.ip=127.0.0.1", "--ServerApp.port_retries=0", f"--IdentityProvider.token={token}",
         f"--ServerApp.root_dir={work}", f"--LabApp.app_settings_dir={app_settings}", "--LabApp.news_url=None",
         "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"],
        env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"

    def answers() -> bool:
        if server.poll() is not None:
            pytest.fail(f"JupyterLab exited: {(root / 'server.log').read_text()[-2000:]}")
        try:
            _api(base, token, "/api/status")
            return True
        except OSError:
            return False

    try:
        _wait(answers, 60, "JupyterLab's server to answer /api/status", 0.5)
        notification = _api(base, token, "/lab/api/settings/@jupyterlab/apputils-extension:notification")
        user, defaults = notification.get("settings", {}), notification.get("schema", {}).get("properties", {})
        took = {"user settings": (user.get("fetchNews"), user.get("doNotDisturbMode")),
                "overrides.json": (defaults.get("fetchNews", {}).get("default"),
                                   defaults.get("doNotDisturbMode", {}).get("default"))}
        assert all(v == ("false", True) for v in took.values()), (
            f"JupyterLab did not take the settings that keep its news and toasts off (fetchNews, doNotDisturbMode): "
            f"{took}")
        yield base, token
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    # The flags that keep Chromium off the (closed) network and working as root without a GPU.
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
                 "--no-first-run", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--enable-unsafe-swiftshader", "--window-size=1500,1800",
                 f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})  # the console, for the 3D viewers' errors
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


def _wait(condition, timeout: float, what: str, interval: float = 0.05):
    """``condition()``'s first true value, polled for ``timeout`` base seconds times the scale factor."""
    scale = _timeout_scale()
    end = time.monotonic() + timeout * scale
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout * scale:.1f} s waiting for {what} ({timeout:.0f} s x "
                         f"{TIMEOUT_SCALE_ENV}={scale:g}; {_load()}: the machine may be loaded, set a larger "
                         f"{TIMEOUT_SCALE_ENV} to wait longer)")


def _kernel_state(base: str, token: str, notebook: str) -> str | None:
    """The execution state JupyterLab's server holds for the kernel of ``notebook`` ("idle", "busy", ...)."""
    for session in _api(base, token, "/api/sessions"):
        if session.get("path") == notebook and session.get("kernel"):
            return session["kernel"].get("execution_state")
    return None


def _run_menu(driver, command: str, what: str) -> None:
    """Click JupyterLab's Run menu, then its item for ``command`` (e.g. ``runmenu:run-all``)."""
    from selenium.webdriver.common.by import By

    menu = _wait(lambda: [m for m in driver.find_elements(By.CSS_SELECTOR, ".lm-MenuBar-itemLabel")
                          if m.text == "Run"], 60, "JupyterLab's menu bar")
    menu[0].click()
    item = _wait(lambda: driver.find_elements(By.CSS_SELECTOR, f'.lm-Menu-item[data-command="{command}"]'), 10, what)
    item[0].click()


def _run_all(driver, base: str, token: str, notebook: str) -> None:
    """Run → Run All Cells, once the kernel is idle; again if no cell has started (a click can land too early)."""
    _wait(lambda: _kernel_state(base, token, notebook) == "idle", 90,
          f"the kernel of {notebook} to start and be idle (/api/sessions)", 0.25)
    for _ in range(3):
        _run_menu(driver, "runmenu:run-all", "Run → Run All Cells")
        try:
            _wait(lambda: any(re.search(r"[*\d]", p) for p in driver.execute_script(PROMPTS_JS)), 15,
                  "the first cell to start", 0.25)
            return
        except AssertionError:
            continue
    raise AssertionError("Run All Cells started no cell (three tries)")


PROMPTS_JS = "return Array.from(document.querySelectorAll('.jp-CodeCell .jp-InputPrompt')).map(e => e.textContent)"

#: Each panel: the knobs (label, kind, shown value) and what its output area shows.
PANELS_JS = r"""
return Array.from(document.querySelectorAll('.widget-interact')).map(p => {
  const knobs = [];
  p.querySelectorAll(':scope > .widget-slider, :scope > .widget-checkbox, :scope > .widget-dropdown').forEach(w => {
    if (w.classList.contains('widget-checkbox')) {
      knobs.push([w.querySelector('.widget-label-basic span').textContent, 'checkbox',
                  w.querySelector('input').checked ? 'True' : 'False']);
    } else if (w.classList.contains('widget-dropdown')) {
      const s = w.querySelector('select');
      knobs.push([w.querySelector('.widget-label').textContent, 'dropdown', s.options[s.selectedIndex].text]);
    } else {
      knobs.push([w.querySelector('.widget-label').textContent, 'slider', w.querySelector('.widget-readout').textContent]);
    }
  });
  const out = p.querySelector(':scope > .widget-output');
  const img = out ? out.querySelector('img') : null;
  const called = out ? Array.from(out.querySelectorAll('pre')).map(e => e.textContent)
                         .find(t => t.startsWith('called with: ')) : undefined;
  return {knobs: knobs, image: img ? img.getAttribute('src') : null, called: called || null,
          text: out ? out.textContent.slice(0, 3000) : ''};
});
"""


def _called_with(line: str) -> dict[str, str]:
    return dict(part.split(" = ", 1) for part in line[len("called with: "):].split(", "))


def _same(shown: str, used: str) -> bool:
    try:
        a, b = float(shown), float(used)
    except ValueError:
        return shown == used
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _check_readouts(panel: dict, where: str) -> dict[str, str]:
    assert panel["called"], f"{where}: no 'called with: ...' line in the panel's output"
    used = _called_with(panel["called"])
    shown = {label: value for label, _, value in panel["knobs"]}
    assert set(shown) == set(used), f"{where}: knobs {sorted(shown)} but the callback received {sorted(used)}"
    wrong = {k: (shown[k], used[k]) for k in shown if not _same(shown[k], used[k])}
    assert not wrong, f"{where}: readout differs from the value the callback used (readout, used): {wrong}"
    return used


def _errors(driver) -> list[str]:
    texts = driver.execute_script(
        "return Array.from(document.querySelectorAll('.jp-OutputArea-output'))"
        ".filter(e => e.getAttribute('data-mime-type') === 'application/vnd.jupyter.stderr')"
        ".map(e => e.textContent)")
    return [t[:500] for t in texts if TRACEBACK.search(t)]


#: Notebooks that show a 3D viewer (notebook 07's needs the real images).
VIEWERS = {"02_global_alignment": 2, "06_pipeline_and_ablation": 2, "07_real_images": 2}


def _check_3d_viewers(driver, path: Path) -> None:
    """Each scene3d viewer's iframe draws into a canvas, with no error in the browser's console."""
    from selenium.webdriver.common.by import By

    driver.get_log("browser")  # drop what loading JupyterLab itself logged
    frames = driver.find_elements(By.CSS_SELECTOR, "iframe.gmsfm-scene3d")
    expected = VIEWERS.get(path.stem, 0)
    if path.stem == "07_real_images" and not os.environ.get("GMSFM_DATA"):
        expected = 0  # without the images its viewer cell prints a message instead
    assert len(frames) == expected, f"{path.stem}: {len(frames)} 3D viewers, expected {expected}"
    for k, frame in enumerate(frames):
        driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", frame)
        driver.switch_to.frame(frame)
        try:
            size = _wait(lambda: driver.execute_script(
                "const c = document.querySelector('canvas'); return c && c.width > 0 && c.height > 0 ? "
                "[c.width, c.height] : null"), 60, f"{path.stem} viewer {k} to draw into a canvas", 0.25)
        finally:
            driver.switch_to.default_content()
        time.sleep(1.0)  # let three.js render a frame before the picture
        frame.screenshot(str(OUT / f"{path.stem}_viewer{k}.png"))
        errors = [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, f"{path.stem} viewer {k} ({size[0]}x{size[1]} canvas): console errors {errors}"


def _shut_down_kernels(base: str, token: str) -> None:
    for session in _api(base, token, "/api/sessions"):
        _api(base, token, f"/api/sessions/{session['id']}", method="DELETE")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_panel_shows_and_redraws_in_jupyterlab(path, lab, browser):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    base, token = lab
    OUT.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    browser.get(f"{base}/lab/tree/{path.name}?token={token}&reset")
    try:
        _wait(lambda: browser.find_elements(By.CSS_SELECTOR, ".jp-Notebook .jp-CodeCell"), 90, "the notebook")
        _run_all(browser, base, token, path.name)

        def finished():
            dialogs = browser.find_elements(By.CSS_SELECTOR, ".jp-Dialog")
            assert not dialogs, f"{path.name}: a dialog blocks the notebook: {dialogs[0].text[:200]!r}"
            prompts = browser.execute_script(PROMPTS_JS)
            return (prompts and not any("*" in p for p in prompts) and any(re.search(r"\d", p) for p in prompts)
                    and _kernel_state(base, token, path.name) == "idle")

        _wait(finished, RUN_ALL_TIMEOUT_S, f"{path.name} to run (no cell [*], the kernel idle)", interval=0.5)
        time.sleep(1.0)  # let the last outputs render
        run_seconds = time.monotonic() - start
        errors = _errors(browser)
        assert not errors, f"{path.name}: error output after Run All:\n" + "\n---\n".join(errors)
        prompts = browser.execute_script(PROMPTS_JS)
        not_run = [i for i, p in enumerate(prompts) if not re.search(r"\d", p)]
        assert not not_run, f"{path.name}: Run All stopped; code cells {not_run} (0-based) never ran"
        checks = sum('ex.check("' in "".join(c["source"]) for c in json.loads(path.read_text())["cells"])
        stubs = browser.execute_script(
            "return Array.from(document.querySelectorAll('.jp-OutputArea-output'))"
            ".filter(e => e.getAttribute('data-mime-type') === 'application/vnd.jupyter.stderr'"
            " && e.textContent.includes('not implemented yet')).length")
        assert checks >= 1 and stubs == checks, (
            f"{path.name}: {stubs} check outputs say 'not implemented yet', expected one per exercise ({checks})")

        _check_3d_viewers(browser, path)

        boxes = browser.find_elements(By.CSS_SELECTOR, ".widget-interact")
        panels = browser.execute_script(PANELS_JS)
        assert panels, f"{path.name}: no widget panel was rendered"
        for index, (box, panel) in enumerate(zip(boxes, panels)):
            where = f"{path.stem} panel {index}"
            assert panel["image"] and panel["image"].startswith("data:image/png"), (
                f"{where}: the output area holds no image (it shows: {panel['text'][:200]!r})")
            used = _check_readouts(panel, where)
            off_paper = {k: used[k] for k in used if k in PAPER_DEFAULTS and not _same(used[k], str(PAPER_DEFAULTS[k]))}
            assert not off_paper, f"{where}: knobs not at the paper's value {PAPER_DEFAULTS}: {off_paper}"
            browser.execute_script("arguments[0].scrollIntoView({block: 'start'})", box)
            box.screenshot(str(OUT / f"{path.stem}_panel{index}_before.png"))

            sliders = [k for k, kind, _ in panel["knobs"] if kind == "slider"]
            moved = MOVED_KNOB.get((path.stem, index), sliders[0])
            slider = [w for w in box.find_elements(By.CSS_SELECTOR, ":scope > .widget-slider")
                      if w.find_element(By.CSS_SELECTOR, ".widget-label").text == moved][0]
            handle = slider.find_element(By.CSS_SELECTOR, ".noUi-handle")
            at_end = handle.get_attribute("aria-valuenow") == handle.get_attribute("aria-valuemax")
            t0 = time.monotonic()
            handle.send_keys(Keys.ARROW_LEFT if at_end else Keys.ARROW_RIGHT)

            def redrawn():
                now = browser.execute_script(PANELS_JS)[index]
                return now if now["image"] and now["image"] != panel["image"] and now["called"] != panel["called"] \
                    else None

            after = _wait(redrawn, REDRAW_TIMEOUT_S, f"{where} to redraw after moving {moved}")
            latency = time.monotonic() - t0
            contention = _contention()
            time.sleep(0.3)  # the readouts settle with the same message; read them once more
            after = browser.execute_script(PANELS_JS)[index]
            used_after = _check_readouts(after, f"{where} after moving {moved}")
            assert not _same(used_after[moved], used[moved]), f"{where}: {moved} did not change"
            box.screenshot(str(OUT / f"{path.stem}_panel{index}_after.png"))
            # measured, never asserted: a slow machine is not a broken panel. That the panels of 01, 04, 06 and 07
            # only redraw (no optimiser, no verification of every pair) is counted, not timed: tests/test_widgets.py
            _REPORT.append({"panel": where, "moved": f"{moved} {used[moved]} -> {used_after[moved]}",
                            "redraw_s": round(latency, 2), "run_all_s": round(run_seconds, 1),
                            "contention": contention})
    finally:
        browser.save_screenshot(str(OUT / f"{path.stem}_page.png"))
        _shut_down_kernels(base, token)


@pytest.fixture(scope="module", autouse=True)
def _write_report(request):
    yield
    if not _REPORT:
        return
    lines = ["| panel | knob moved | redraw s | contention (load per core, >= 1) | Run All s |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['panel']} | {r['moved']} | {r['redraw_s']:.2f} | {r['contention']:.2f} | "
              f"{r['run_all_s']:.1f} |" for r in _REPORT]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "report.md").write_text("\n".join(lines) + "\n")
    with request.config.pluginmanager.get_plugin("capturemanager").global_and_fixture_disabled():
        print(f"\nbrowser panels ({OUT}):\n" + "\n".join(lines))


# ----------------------------------------------------------------------------- the student edition, as students use it
#: The student notebook opened: the one whose first exercise is cheapest to reach. Notebook 01's first
#: check (01.2, camera centres) follows only cheap cells (a saved scene, its synthesis again, one figure);
#: 02 and 03 run global alignment before their first check, 04 GVP, 06 two whole pipelines.
STUDENT_NOTEBOOK = "01_mast3r_outputs"
#: What the student types in place of the stub (one line, at the stub's indentation): a right answer
#: written differently from the teaching notebook's, then the classic mistake and the hint it must show.
STUDENT_RIGHT = "return np.stack([-T[:3, :3].T @ T[:3, 3] for T in cam_from_world])"
STUDENT_WRONG = "return cam_from_world[:, :3, 3]"
STUDENT_HINT = "the translation of cam_from_world is where the world origin lands in the camera"

#: One cell of the notebook (by index among all cells): its prompt, its editor's lines, its outputs (mime, text).
CELL_JS = r"""
const cell = document.querySelectorAll('.jp-Notebook .jp-Cell')[arguments[0]];
const prompt = cell.querySelector('.jp-InputPrompt');
return {prompt: prompt ? prompt.textContent : '',
        lines: Array.from(cell.querySelectorAll('.cm-content .cm-line')).map(e => e.textContent),
        outputs: Array.from(cell.querySelectorAll('.jp-OutputArea-output'))
                      .map(e => [e.getAttribute('data-mime-type') || '', e.textContent])};
"""

#: Whether each main-area tab of the document named arguments[0] shows unsaved changes.
TAB_DIRTY_JS = r"""
return Array.from(document.querySelectorAll('.lm-DockPanel-tabBar .lm-TabBar-tab'))
  .filter(t => t.textContent.includes(arguments[0])).map(t => t.classList.contains('jp-mod-dirty'));
"""


@pytest.fixture(scope="module")
def student_edition(tmp_path_factory) -> Path:
    """The student edition of STUDENT_NOTEBOOK, built by gmsfm_lite.classroom from a copy of the real notebook."""
    pytest.importorskip("nbgrader")
    from gmsfm_lite.classroom import build_editions

    source = tmp_path_factory.mktemp("student-source")
    shutil.copyfile(REPO / "notebooks" / f"{STUDENT_NOTEBOOK}.ipynb", source / f"{STUDENT_NOTEBOOK}.ipynb")
    built = build_editions(source, tmp_path_factory.mktemp("student-build") / "class")
    return built.student_dir / f"{STUDENT_NOTEBOOK}.ipynb"


def _cell(driver, index: int) -> dict:
    return driver.execute_script(CELL_JS, index)


def _ran_again(driver, base: str, token: str, notebook: str, index: int, before: str):
    """The cell's state once it ran after ``before`` (its prompt then): a new number, the kernel idle, and every
    output's text drawn (on a loaded machine the output area can show up a moment before its text)."""
    now = _cell(driver, index)
    return now if (re.search(r"\d", now["prompt"]) and now["prompt"] != before and now["outputs"]
                   and all(text for _, text in now["outputs"])
                   and _kernel_state(base, token, notebook) == "idle") else None


def _type_in_place_of_last_line(driver, cell_element, text: str) -> None:
    """Click into the cell's editor, select its last line (after the indentation) and type ``text`` over it.

    Typed key by key into CodeMirror, as a student types: Ctrl+End goes to the end of the cell, Shift+Home
    selects back to the end of the line's indentation; what is typed replaces the selection.
    """
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    editor = cell_element.find_element(By.CSS_SELECTOR, ".cm-content")
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", editor)
    editor.click()
    _wait(lambda: driver.execute_script("return document.activeElement === arguments[0]", editor), 10,
          "the cell's editor to take the focus")
    (ActionChains(driver).key_down(Keys.CONTROL).send_keys(Keys.END).key_up(Keys.CONTROL)
     .key_down(Keys.SHIFT).send_keys(Keys.HOME).key_up(Keys.SHIFT).perform())
    ActionChains(driver).send_keys(text).perform()


def _shift_enter(driver) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    ActionChains(driver).key_down(Keys.SHIFT).send_keys(Keys.ENTER).key_up(Keys.SHIFT).perform()


def _streams(cell: dict, kind: str) -> str:
    return "".join(text for mime, text in cell["outputs"] if mime == f"application/vnd.jupyter.{kind}")


def test_student_edition_stub_answer_and_hint_in_jupyterlab(lab, browser, student_edition):
    """A student opens the student edition, runs up to the first check ("not implemented yet"), types the
    answer in place of the stub ("✓"), then a classic mistake (its hint)."""
    from selenium.webdriver.common.by import By

    base, token = lab
    OUT.mkdir(parents=True, exist_ok=True)
    name = f"student/{student_edition.name}"
    _api(base, token, "/api/contents/student", "PUT", {"type": "directory"})
    _api(base, token, f"/api/contents/{name}", "PUT",
         {"type": "notebook", "format": "json", "content": json.loads(student_edition.read_text())})
    cells = json.loads(student_edition.read_text())["cells"]
    solution = next(i for i, c in enumerate(cells) if c["metadata"].get("nbgrader", {}).get("solution"))
    check = solution + 1
    assert cells[check]["metadata"]["nbgrader"].get("grade"), "the first solution cell is not followed by its check"
    stub_line = "".join(cells[solution]["source"]).split("\n")[-1]
    assert stub_line.strip() == 'raise NotImplementedError("not implemented yet")', stub_line
    indent = stub_line[:len(stub_line) - len(stub_line.lstrip())]
    start = time.monotonic()
    browser.get(f"{base}/lab/tree/{name}?token={token}&reset")
    try:
        shown = _wait(lambda: browser.find_elements(By.CSS_SELECTOR, ".jp-Notebook .jp-Cell"), 90, "the notebook")
        _wait(lambda: len(browser.find_elements(By.CSS_SELECTOR, ".jp-Notebook .jp-Cell")) == len(cells), 30,
              f"all {len(cells)} cells in the page")
        shown = browser.find_elements(By.CSS_SELECTOR, ".jp-Notebook .jp-Cell")
        _wait(lambda: _kernel_state(base, token, name) == "idle", 90,
              f"the kernel of {name} to start and be idle (/api/sessions)", 0.25)

        # 1. select the check cell, Run → Run All Above Selected Cell, then Run → Run Selected Cell
        prompt = shown[check].find_element(By.CSS_SELECTOR, ".jp-InputPrompt")
        browser.execute_script("arguments[0].scrollIntoView({block: 'center'})", prompt)
        prompt.click()
        _wait(lambda: "jp-mod-active" in shown[check].get_attribute("class"), 10, "the check cell to be selected")
        _run_menu(browser, "notebook:run-all-above", "Run → Run All Above Selected Cell")

        def above_ran():
            prompts = [_cell(browser, i)["prompt"] for i, c in enumerate(cells[:check]) if c["cell_type"] == "code"]
            return (all(re.search(r"\d", p) for p in prompts) and not any("*" in p for p in prompts)
                    and _kernel_state(base, token, name) == "idle")

        _wait(above_ran, 300, f"the {check} cells above the first check to run", 0.5)
        errors = _errors(browser)
        assert not errors, f"{name}: error output above the first check:\n" + "\n---\n".join(errors)
        assert "jp-mod-active" in shown[check].get_attribute("class"), "the check cell is no longer selected"
        _run_menu(browser, "notebook:run-cell", "Run → Run Selected Cell and Do not Advance")
        stub = _wait(lambda: _ran_again(browser, base, token, name, check, ""), 120, "the check cell's verdict")
        assert "not implemented yet" in _streams(stub, "stderr") and _streams(stub, "stdout") == "", stub["outputs"]
        reached = time.monotonic() - start
        shown[check].screenshot(str(OUT / "student_check_stub.png"))

        # 2. the right answer, typed over the stub: the check passes
        for text, verdict in ((STUDENT_RIGHT, "pass"), (STUDENT_WRONG, "hint")):
            _type_in_place_of_last_line(browser, shown[solution], text)
            lines = _wait(lambda: (lambda got: got if got and got[-1] == indent + text else None)(
                _cell(browser, solution)["lines"]), 10, f"the editor to show the typed line {text!r}")
            assert lines[:-1] == "".join(cells[solution]["source"]).split("\n")[:-1], (
                f"typing changed more than the stub's line: {lines}")
            before = _cell(browser, check)["prompt"]
            _shift_enter(browser)  # runs the solution cell, moves to the check cell
            _wait(lambda: "jp-mod-active" in shown[check].get_attribute("class"), 30,
                  "Shift+Enter to move on to the check cell")
            _shift_enter(browser)  # runs the check
            after = _wait(lambda: _ran_again(browser, base, token, name, check, before), 120,
                          f"the check cell's verdict on {text!r}")
            out, err = _streams(after, "stdout"), _streams(after, "stderr")
            shown[check].screenshot(str(OUT / f"student_check_{verdict}.png"))
            if verdict == "pass":
                assert out.startswith("✓ Exercise 01.2") and err == "", after["outputs"]
            else:
                assert out == "" and err.startswith("✗ Exercise 01.2") and f"hint: {STUDENT_HINT}" in err, \
                    after["outputs"]
        assert not _errors(browser)

        # 3. save (Ctrl+S, as a student hands in): the file holds the typed line and the check cell as it was
        from selenium.webdriver.common.action_chains import ActionChains
        from selenium.webdriver.common.keys import Keys

        def dirty() -> list[bool]:
            return browser.execute_script(TAB_DIRTY_JS, student_edition.name)

        assert dirty() == [True], f"the notebook's tab should show unsaved changes: {dirty()}"
        ActionChains(browser).key_down(Keys.CONTROL).send_keys("s").key_up(Keys.CONTROL).perform()
        _wait(lambda: dirty() == [False], 30, "Ctrl+S to save the notebook (its tab no longer marked dirty)")
        saved = _api(base, token, f"/api/contents/{name}")["content"]["cells"]
        assert saved[solution]["source"].split("\n")[-1] == indent + STUDENT_WRONG
        assert saved[check]["source"] == "".join(cells[check]["source"])
        _REPORT_STUDENT.append(f"{name}: first check reached and run in {reached:.1f} s, whole test "
                               f"{time.monotonic() - start:.1f} s ({_load()})")
    finally:
        browser.save_screenshot(str(OUT / "student_page.png"))
        _shut_down_kernels(base, token)


_REPORT_STUDENT: list[str] = []


@pytest.fixture(scope="module", autouse=True)
def _write_student_report(request):
    yield
    if _REPORT_STUDENT:
        with request.config.pluginmanager.get_plugin("capturemanager").global_and_fixture_disabled():
            print("\nstudent edition in JupyterLab:\n" + "\n".join(_REPORT_STUDENT))
