#!/usr/bin/env python
"""Browser check of the teaching notebooks: JupyterLab + headless Chromium.

Every teaching notebook (default: ``notebooks/NN_*.ipynb``, all 7, in order;
``--notebook`` once or more to choose) is opened in one JupyterLab in one
headless Chromium, run top to bottom, and its first widget is moved. In order
(each step is timed and named in a failure message):

1. copy the notebooks (outputs and saved widget state stripped) into a
   temporary directory, so that JupyterLab's autosave never writes into the
   repository's ``notebooks/``; the notebooks' own folder goes first on the
   kernels' ``PYTHONPATH``, so a helper package beside them imports as usual;
2. start the venv's JupyterLab on 127.0.0.1 with a free port, a random token,
   ``--no-browser`` and the temporary directory as server root, with its
   config, settings, workspaces and runtime directories isolated in the
   temporary directory too; wait until ``/api/status`` answers;
3. start headless Chromium through Selenium (``/usr/bin/chromium`` and
   ``/usr/bin/chromedriver``, else the first ``chromium``/``chromedriver``
   on ``PATH``);
4. per notebook: open ``/lab/tree/<notebook>?reset`` (a fresh workspace), wait
   for its kernel to be idle, run all cells (the JupyterLab command
   ``notebook:run-all-cells`` through ``window.jupyterapp``, which the server
   exposes with ``--LabApp.expose_app_in_browser``; or the menu *Run > Run All
   Cells*), wait until every code cell has run (``--run-timeout``), and fail
   on the first error output;
5. find the notebook's first widget that drives a widget ``Output`` (a
   slider, dropdown, toggle buttons, radio buttons or checkbox: in practice the
   first Explorer's first control), record the image (``<img>`` of the
   matplotlib figure, or the text) of that ``Output``, move the control one step
   (a slider by an arrow key, else a drag; a dropdown to the next option; another
   choice; a checkbox toggled), and wait until the output changed;
6. save screenshots under ``--out/<notebook>/`` (``ran_page.png``,
   ``before_page.png``, ``before_widget.png``, ``after_page.png``,
   ``after_widget.png``; ``failure_page.png`` on failure), shut the kernel
   down and go on with the next notebook; the JupyterLab/chromedriver/console
   logs go to ``--out``.

A failing notebook does not stop the others; the end lists every notebook
(ok or FAILED, with the step) and the timings. Exit code 0 when all passed,
1 when one failed, 130 when interrupted. JupyterLab, its kernels and the
browser are always shut down, also on Ctrl-C or SIGTERM. About 3.5 min for
the 7 notebooks on the project's 2-core machine.

Usage::

    .venv/bin/python tests/browser_check.py [--notebook PATH ...] [--out out/browser] [--timeout S]

This is a script, not a pytest module (no ``test_`` prefix); its pure parts
are unit-tested in ``tests/test_browser_check_unit.py``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
FIXTURE_NOTEBOOK = ROOT / "tests" / "browser" / "widget_fixture.ipynb"
DEFAULT_OUT = Path("out") / "browser"
DEFAULT_TIMEOUT_S = 120.0
DEFAULT_RUN_TIMEOUT_S = 300.0
HOST = "127.0.0.1"
CHROMIUM_CANDIDATES = ("/usr/bin/chromium",)
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
DRIVER_CANDIDATES = ("/usr/bin/chromedriver",)
DRIVER_NAMES = ("chromedriver",)
INSTALL_HINT = ("install them with: sudo apt-get update && "
                "sudo apt-get install -y chromium chromium-driver")

# JupyterLab user settings written into the isolated settings directory:
# render every cell (no virtual scrolling, so the widget is in the DOM
# wherever it is), and no news/update toasts over the page.
LAB_SETTINGS = {
    "@jupyterlab/notebook-extension/tracker.jupyterlab-settings": {"windowingMode": "none"},
    "@jupyterlab/apputils-extension/notification.jupyterlab-settings": {
        "fetchNews": "false", "checkForUpdates": False},
}


def log(msg: str) -> None:
    print(f"[browser-check] {msg}", flush=True)


class CheckFailed(Exception):
    """A step of the check failed; ``step`` names it."""

    def __init__(self, step: str, message: str):
        super().__init__(f"{step}: {message}")
        self.step = step
        self.message = message


class Steps:
    """Times named steps; turns any error inside one into :class:`CheckFailed`."""

    def __init__(self):
        self.records: list[tuple[str, float]] = []
        self.t0 = time.perf_counter()

    @contextlib.contextmanager
    def step(self, name: str):
        log(f"{name} ...")
        t = time.perf_counter()
        try:
            yield
        except (CheckFailed, KeyboardInterrupt, SystemExit):
            raise
        except Exception as e:  # noqa: BLE001 - reported with the step's name
            text = error_text(e)
            raise CheckFailed(name, f"{type(e).__name__}: {text}") from e
        finally:
            self.records.append((name, time.perf_counter() - t))

    def report(self) -> str:
        lines = [f"  {secs:6.1f} s  {name}" for name, secs in self.records]
        lines.append(f"  {time.perf_counter() - self.t0:6.1f} s  total")
        return "\n".join(lines)


# --------------------------------------------------------------------- pure parts

def error_text(e: BaseException) -> str:
    """One readable message for ``e``: Selenium's ``msg`` without its stack trace."""
    text = getattr(e, "msg", None) or str(e)
    text = text.split("\nStacktrace:")[0].strip()
    return text or "(no message)"


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    p = argparse.ArgumentParser(
        prog="browser_check.py",
        description="Run the teaching notebooks in JupyterLab in headless Chromium, move each "
                    "one's first widget and check that the widget's output changes.")
    p.add_argument("--notebook", type=Path, action="append", dest="notebooks", default=None,
                   metavar="NOTEBOOK",
                   help="notebook to check; repeat for several (default: every notebooks/NN_*.ipynb, "
                        f"in order; the fixture is {FIXTURE_NOTEBOOK.relative_to(ROOT)})")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help="folder for screenshots and logs (default: out/browser)")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S,
                   help="timeout of each wait, in seconds (default: %(default)s)")
    p.add_argument("--run-timeout", type=float, default=DEFAULT_RUN_TIMEOUT_S,
                   help="timeout for running all cells of one notebook, in seconds "
                        "(default: %(default)s)")
    p.add_argument("--run-via", choices=("api", "menu"), default="api",
                   help="how to run all cells: the JupyterLab command through window.jupyterapp "
                        "(default; falls back to the menu if the app is not exposed) or the "
                        "menu Run > Run All Cells")
    p.add_argument("--chromium", default=None, help="Chromium binary (default: /usr/bin/chromium, "
                                                    "else chromium on PATH)")
    p.add_argument("--chromedriver", default=None, help="chromedriver (default: "
                                                        "/usr/bin/chromedriver, else on PATH)")
    p.add_argument("--window-size", default="1400,1000", help="browser window WIDTH,HEIGHT")
    p.add_argument("--keep-tmp", action="store_true", help="keep the temporary server root")
    args = p.parse_args(argv)
    if not args.timeout > 0:
        p.error(f"--timeout must be > 0 s, got {args.timeout}")
    if not args.run_timeout > 0:
        p.error(f"--run-timeout must be > 0 s, got {args.run_timeout}")
    if args.notebooks is None:
        args.notebooks = default_notebooks()
    try:
        args.window = parse_window_size(args.window_size)
    except ValueError as e:
        p.error(str(e))
    return args


def default_notebooks(folder: Path = NOTEBOOKS) -> list[Path]:
    """The teaching notebooks checked by default: ``folder/NN_*.ipynb``, in order."""
    return sorted(Path(folder).glob("[0-9][0-9]_*.ipynb"))


def parse_window_size(text: str) -> tuple[int, int]:
    """``"1400,1000"`` (or ``1400x1000``) -> ``(1400, 1000)``; ValueError otherwise."""
    parts = text.lower().replace("x", ",").split(",")
    try:
        w, h = (int(s) for s in parts)
    except ValueError:
        raise ValueError(f"--window-size must be WIDTH,HEIGHT, got {text!r}") from None
    if w < 200 or h < 200:
        raise ValueError(f"--window-size too small: {w}x{h} (min 200x200)")
    return w, h


def free_port(host: str = HOST) -> int:
    """A TCP port on ``host`` that is free right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def new_token() -> str:
    """A random server token (48 hex digits)."""
    return secrets.token_hex(24)


def copy_notebook(src: Path, dest_dir: Path) -> Path:
    """Copy notebook ``src`` into ``dest_dir`` without outputs; return the copy.

    Outputs, execution counts and the saved widget state are removed, so that
    "every code cell has run" can be told from the execution counts and no
    stale widget is shown. Raises FileNotFoundError / ValueError for a missing
    or unreadable notebook.
    """
    import nbformat

    src = Path(src)
    if not src.is_file():
        raise FileNotFoundError(f"notebook not found: {src}")
    if src.suffix != ".ipynb":
        raise ValueError(f"not a notebook (.ipynb): {src}")
    try:
        nb = nbformat.read(src, as_version=4)
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"cannot read notebook {src}: {e}") from e
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    nb.metadata.pop("widgets", None)
    dest_dir = Path(dest_dir)
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / src.name
    nbformat.write(nb, dest)
    return dest


def lab_url(port: int, notebook_name: str, token: str, host: str = HOST) -> str:
    """URL that opens ``notebook_name`` (relative to the server root) in JupyterLab."""
    path = urllib.parse.quote(notebook_name)
    return f"http://{host}:{port}/lab/tree/{path}?token={urllib.parse.quote(token)}"


def jupyter_command(port: int, token: str, root_dir: Path, python: str = sys.executable,
                    as_root: bool | None = None) -> list:
    """The ``jupyter lab`` command line (the venv's: ``python -m jupyterlab``).

    ``as_root`` (default: whether this process runs as root, as in CI
    containers) adds ``--allow-root``.
    """
    if as_root is None:
        as_root = hasattr(os, "geteuid") and os.geteuid() == 0
    return [python, "-m", "jupyterlab", "--no-browser", f"--ip={HOST}", f"--port={port}",
            "--port-retries=0", f"--IdentityProvider.token={token}",
            f"--ServerApp.root_dir={root_dir}", "--LabApp.expose_app_in_browser=True",
            "--ServerApp.terminals_enabled=False", "--LabApp.news_url=",
            "--LabApp.extension_manager=readonly"] + (["--allow-root"] if as_root else [])


def jupyter_env(base: Path, environ=None, python: str = sys.executable, pythonpath=()) -> dict:
    """Environment of the JupyterLab process: config/settings/state isolated under ``base``.

    ``pythonpath``: folders put first on the kernels' ``PYTHONPATH`` -- the notebooks'
    own folder, so that a helper package beside the notebooks imports from the copies
    the way it does from the originals.
    """
    env = dict(os.environ if environ is None else environ)
    dirs = {"JUPYTER_CONFIG_DIR": "jupyter-config", "JUPYTER_RUNTIME_DIR": "jupyter-runtime",
            "JUPYTERLAB_SETTINGS_DIR": "lab-settings", "JUPYTERLAB_WORKSPACES_DIR": "lab-workspaces",
            "IPYTHONDIR": "ipython"}
    for var, name in dirs.items():
        env[var] = str(Path(base) / name)
    env["PATH"] = str(Path(python).parent) + os.pathsep + env.get("PATH", "")
    env.pop("JUPYTER_TOKEN", None)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([*map(str, pythonpath)]
                                            + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


def write_lab_settings(settings_dir: Path, settings: dict = LAB_SETTINGS) -> list[Path]:
    """Write JupyterLab user-settings files (``plugin-dir/name.jupyterlab-settings``)."""
    written = []
    for rel, content in settings.items():
        path = Path(settings_dir) / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(content, indent=2))
        written.append(path)
    return written


def find_executable(explicit, candidates, names, which=shutil.which):
    """``explicit`` if given, else the first existing executable of ``candidates``,
    else the first of ``names`` found on PATH; None when nothing is found."""
    if explicit:
        p = Path(explicit)
        if p.is_file() and os.access(p, os.X_OK):
            return str(p)
        return which(str(explicit))
    for c in candidates:
        if Path(c).is_file() and os.access(c, os.X_OK):
            return str(c)
    for n in names:
        found = which(n)
        if found:
            return found
    return None


def image_digest(sig: dict) -> str:
    """Short hash of an output signature (for the log)."""
    return hashlib.sha1(json.dumps(sig, sort_keys=True).encode()).hexdigest()[:12]


def output_changed(before: dict, after: dict) -> bool:
    """True when the widget output ``after`` shows something and differs from ``before``."""
    if not after or not (after.get("images") or after.get("text", "").strip()):
        return False
    return (after.get("images"), after.get("text")) != (before.get("images"), before.get("text"))


# ------------------------------------------------------------------- JupyterLab

class JupyterLab:
    """The JupyterLab server process (own session, so that its kernels go with it)."""

    def __init__(self, root_dir: Path, state_dir: Path, log_path: Path, extra_path=()):
        self.root_dir, self.state_dir, self.log_path = root_dir, state_dir, log_path
        self.extra_path = list(extra_path)
        self.port = free_port()
        self.token = new_token()
        self.proc = None
        self._log = None

    @property
    def base(self) -> str:
        return f"http://{HOST}:{self.port}"

    def start(self):
        env = jupyter_env(self.state_dir, pythonpath=self.extra_path)
        write_lab_settings(Path(env["JUPYTERLAB_SETTINGS_DIR"]))
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(jupyter_command(self.port, self.token, self.root_dir),
                                     cwd=self.root_dir, env=env, stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    def api(self, path: str, method: str = "GET", timeout: float = 5.0):
        req = urllib.request.Request(self.base + path, method=method,
                                     headers={"Authorization": f"token {self.token}"})
        with urllib.request.urlopen(req, timeout=timeout) as r:
            body = r.read()
        return json.loads(body) if body else None

    def log_tail(self, n: int = 15) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + s for s in lines[-n:])

    def wait_ready(self, timeout: float):
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"jupyter lab exited with code {self.proc.returncode}; "
                                   f"log {self.log_path}:\n{self.log_tail()}")
            try:
                status = self.api("/api/status", timeout=2.0)
                return status
            except (urllib.error.URLError, ConnectionError, TimeoutError, OSError) as e:
                last = e
            time.sleep(0.2)
        raise TimeoutError(f"jupyter lab did not answer /api/status within {timeout:.0f} s "
                           f"(last error: {last}); log {self.log_path}:\n{self.log_tail()}")

    def stop(self):
        if self.proc is None:
            return
        if self.proc.poll() is None:
            with contextlib.suppress(Exception):
                self.api("/api/shutdown", method="POST", timeout=5.0)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._signal_group(signal.SIGTERM)
                try:
                    self.proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._signal_group(signal.SIGKILL)
                    self.proc.wait(timeout=10)
        # Kernels left behind in the server's session (there should be none).
        self._signal_group(signal.SIGKILL)
        if self._log:
            self._log.close()

    def _signal_group(self, sig):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)


# ---------------------------------------------------------------------- browser

def start_browser(args, profile_dir: Path, out: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    chromium = find_executable(args.chromium, CHROMIUM_CANDIDATES, CHROMIUM_NAMES)
    driver_path = find_executable(args.chromedriver, DRIVER_CANDIDATES, DRIVER_NAMES)
    missing = [n for n, p in (("chromium", chromium), ("chromedriver", driver_path)) if not p]
    if missing:
        raise RuntimeError(f"{' and '.join(missing)} not found; {INSTALL_HINT}")
    log(f"chromium {chromium}, chromedriver {driver_path}")
    opts = Options()
    opts.binary_location = chromium
    w, h = args.window
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
              f"--window-size={w},{h}", "--no-first-run", "--no-default-browser-check",
              "--disable-extensions", "--disable-background-networking",
              f"--user-data-dir={profile_dir}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    # Own session: a Ctrl-C in the terminal reaches only this script, which
    # then quits the browser cleanly (instead of chromedriver dying under it).
    service = Service(executable_path=driver_path, log_output=str(out / "chromedriver.log"),
                      popen_kw={"start_new_session": True})
    driver = webdriver.Chrome(service=service, options=opts)
    try:
        pgid = os.getpgid(service.process.pid)
    except (AttributeError, OSError):
        pgid = None
    # Only a group of its own may be killed wholesale at the end.
    driver._check_pgid = pgid if pgid == service.process.pid and pgid != os.getpgrp() else None
    driver.set_page_load_timeout(args.timeout)
    driver.set_script_timeout(30)
    return driver


# JavaScript run in the page. ``arguments[0]`` is the notebook's path.
JS_STATE = """
const find = () => {
  const app = window.jupyterapp;
  if (!app) return null;
  for (const w of app.shell.widgets('main'))
    if (w.context && w.context.path === arguments[0]) return w;
  return undefined;
};
const panel = find();
if (panel === null) return {api: false};
if (panel === undefined) return {api: true, panel: false};
const sc = panel.sessionContext;
const kernel = sc.session && sc.session.kernel;
const state = {api: true, panel: true, ready: panel.context.isReady && sc.isReady,
               status: kernel ? kernel.status : null, kernel: kernel ? kernel.name : null,
               total: 0, done: 0, running: 0, errors: [], widgets: 0, id: panel.id};
if (!panel.content) return state;
panel.content.widgets.forEach((cell, i) => {
  const m = cell.model;
  if (m.type !== 'code' || !m.sharedModel.getSource().trim()) return;
  state.total += 1;
  const prompt = cell.node.querySelector('.jp-InputPrompt');
  const busy = prompt ? prompt.textContent.includes('*') : false;
  if (busy) state.running += 1;
  else if (m.executionCount !== null && m.executionCount !== undefined) state.done += 1;
  for (let j = 0; j < m.outputs.length; j++) {
    const o = m.outputs.get(j).toJSON();
    if (o.output_type === 'error')
      state.errors.push({cell: i + 1, ename: o.ename, evalue: o.evalue});
    if (o.data && o.data['application/vnd.jupyter.widget-view+json']) state.widgets += 1;
  }
});
return state;
"""

# The same progress from the DOM only (the menu path, when jupyterapp is not exposed).
JS_DOM_STATE = """
const nb = document.querySelector('.jp-NotebookPanel:not(.lm-mod-hidden) .jp-Notebook');
if (!nb) return {panel: false};
const state = {panel: true, total: 0, done: 0, running: 0, errors: []};
nb.querySelectorAll('.jp-CodeCell').forEach((cell, i) => {
  const src = cell.querySelector('.jp-InputArea-editor');
  if (!src || !src.innerText.trim()) return;
  state.total += 1;
  const p = (cell.querySelector('.jp-InputPrompt') || {}).textContent || '';
  if (p.includes('*')) state.running += 1;
  else if (/\\[\\d+\\]/.test(p)) state.done += 1;
  const err = cell.querySelector('.jp-OutputArea-output[data-mime-type="application/vnd.jupyter.stderr"] pre');
  if (err && /Traceback|Error/.test(err.innerText) && cell.querySelector('.jp-OutputArea-output .ansi-red-fg, .jp-OutputArea-output .ansi-red-intense-fg'))
    state.errors.push({cell: i + 1, ename: 'error', evalue: err.innerText.split('\\n').slice(-3).join(' ')});
});
return state;
"""

JS_RUN_ALL = """
const app = window.jupyterapp;
for (const w of app.shell.widgets('main')) {
  if (w.context && w.context.path === arguments[0]) {
    app.shell.activateById(w.id);
    app.commands.execute('notebook:run-all-cells');
    return true;
  }
}
return false;
"""

JS_SIGNATURE = """
const box = arguments[0];
const outs = Array.from(box.querySelectorAll('.widget-output'));
const images = [], texts = [];
for (const o of outs) {
  o.querySelectorAll('img').forEach(img => images.push(img.getAttribute('src') || ''));
  texts.push(o.innerText.trim());
}
const errored = /Error displaying widget|model not found/.test(box.innerText);
return {images: images, text: texts.join('\\n'), errored: errored};
"""


def wait_for(driver, timeout, condition, message):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.25).until(condition, message)


def save_screens(driver, box, out: Path, prefix: str):
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", box)
    driver.save_screenshot(str(out / f"{prefix}_page.png"))
    box.screenshot(str(out / f"{prefix}_widget.png"))


# JavaScript: the first control of the notebook that drives a widget Output, in page
# order (the first Explorer's first control), with its kind and the box around it.
JS_FIRST_CONTROL = """
const SEL = '.widget-slider, .widget-dropdown, .widget-toggle-buttons, .widget-checkbox, .widget-radio-box';
const boxOf = (el) => {
  let e = el;
  while (e && !e.classList.contains('jp-OutputArea-output')) {
    if (e.querySelector && e.querySelector('.widget-output')) return e;
    e = e.parentElement;
  }
  return null;
};
for (const c of document.querySelectorAll('.jp-Notebook ' + SEL.split(', ').join(', .jp-Notebook '))) {
  if (!c.offsetParent) continue;                      // not displayed
  if (c.parentElement && c.parentElement.closest('.widget-slider, .widget-dropdown, .widget-toggle-buttons, .widget-radio-box')) continue;
  const box = boxOf(c);
  if (!box) continue;
  const kind = c.classList.contains('widget-slider') ? 'slider'
             : c.classList.contains('widget-dropdown') ? 'dropdown'
             : c.classList.contains('widget-toggle-buttons') ? 'toggle-buttons'
             : c.classList.contains('widget-checkbox') ? 'checkbox' : 'radio';
  const label = c.querySelector('.widget-label');
  return {control: c, box: box, kind: kind, label: label ? label.innerText.trim() : ''};
}
return null;
"""

JS_CONTROL_VALUE = """
const c = arguments[0], kind = arguments[1];
if (kind === 'slider') {
  const r = c.querySelector('.widget-readout');
  const h = c.querySelector('.noUi-handle');
  return (r && (r.value || r.innerText || '').trim()) || (h ? h.getAttribute('aria-valuenow') : '?');
}
if (kind === 'dropdown') { const s = c.querySelector('select'); return s ? s.value : '?'; }
if (kind === 'toggle-buttons') {
  const b = c.querySelector('button.mod-active'); return b ? b.innerText.trim() : '?';
}
if (kind === 'checkbox') { const i = c.querySelector('input'); return i ? String(i.checked) : '?'; }
const i = c.querySelector('input:checked'); return i ? i.value : '?';
"""


def move_control(driver, control, kind: str):
    """Change the control one step: a slider by an arrow key (else a drag), a dropdown to
    the next option, toggle buttons / radio buttons to another choice, a checkbox toggled.
    Returns how it was moved; raises when the shown value did not change."""
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    value0 = driver.execute_script(JS_CONTROL_VALUE, control, kind)

    def moved(d):
        return d.execute_script(JS_CONTROL_VALUE, control, kind) != value0

    if kind == "slider":
        handle = control.find_element(By.CSS_SELECTOR, ".noUi-handle")
        aria0, vmax = handle.get_attribute("aria-valuenow"), handle.get_attribute("aria-valuemax")
        key = Keys.ARROW_LEFT if (vmax is not None and aria0 == vmax) else Keys.ARROW_RIGHT
        driver.execute_script("arguments[0].focus();", handle)
        handle.send_keys(key)
        try:
            wait_for(driver, 5, lambda d: moved(d) or handle.get_attribute("aria-valuenow") != aria0, "")
            return "arrow key"
        except TimeoutException:
            dx = -60 if key == Keys.ARROW_LEFT else 60
            ActionChains(driver).click_and_hold(handle).move_by_offset(dx, 0).release().perform()
            wait_for(driver, 5, moved, "the slider handle did not move (arrow key and drag)")
            return "drag"
    if kind == "dropdown":
        sel = Select(control.find_element(By.CSS_SELECTOR, "select"))
        n = len(sel.options)
        if n < 2:
            raise RuntimeError("the first dropdown has a single option")
        i = next((k for k, o in enumerate(sel.options) if o.is_selected()), 0)
        sel.select_by_index((i + 1) % n)
        how = "next option"
    elif kind in ("toggle-buttons", "radio"):
        css = "button:not(.mod-active)" if kind == "toggle-buttons" else "input:not(:checked)"
        others = control.find_elements(By.CSS_SELECTOR, css)
        if not others:
            raise RuntimeError(f"the first {kind} widget has a single choice")
        others[0].click()
        how = "another choice"
    else:
        control.find_element(By.CSS_SELECTOR, "input").click()
        how = "toggled"
    wait_for(driver, 5, moved, f"the {kind} did not change ({how})")
    return how


def check_notebook(driver, lab, args, name: str, steps: Steps, out: Path) -> dict:
    """Open notebook ``name`` (a fresh workspace), run all cells, fail on an error output,
    move its first widget and wait until that widget's output changed; screenshots in
    ``out``. Step names start with the notebook's stem."""
    from selenium.common.exceptions import TimeoutException

    T = args.timeout
    stem = Path(name).stem
    out.mkdir(parents=True, exist_ok=True)
    with steps.step(f"{stem}: open and wait for an idle kernel"):
        driver.get(lab_url(lab.port, name, lab.token) + "&reset")
        wait_for(driver, T, lambda d: d.execute_script(
            "return !!document.querySelector('.jp-Notebook') || !!window.jupyterapp"),
            f"JupyterLab page did not load within {T:.0f} s")
        api = args.run_via == "api" and driver.execute_script("return !!window.jupyterapp")
        if args.run_via == "api" and not api:
            log("window.jupyterapp is not exposed: using the menu")
        if api:
            def idle(d):
                s = d.execute_script(JS_STATE, name)
                return s if s.get("panel") and s.get("ready") and s.get("status") == "idle" else False
            s = wait_for(driver, T, idle, f"kernel of {name} not idle within {T:.0f} s")
            log(f"kernel {s['kernel']} idle; {s['total']} code cells")
        else:
            wait_for(driver, T, lambda d: _kernel_idle(lab), f"kernel of {name} not idle within {T:.0f} s")
            wait_for(driver, T, lambda d: d.find_elements("css selector", ".jp-Notebook .jp-Cell"),
                     "no notebook cells shown")

    with steps.step(f"{stem}: run all cells"):
        t_run = time.perf_counter()
        if api:
            if not driver.execute_script(JS_RUN_ALL, name):
                raise RuntimeError("notebook panel not found in window.jupyterapp")
        else:
            run_all_via_menu(driver, T)
        state_js = JS_STATE if api else JS_DOM_STATE
        last = {}

        def finished(d):
            s = d.execute_script(state_js, name)
            last.update(s)
            idle = (s.get("status") == "idle") if api else _kernel_idle(lab)
            if s.get("errors") and s["running"] == 0 and idle:
                return s
            return s if s["total"] and s["done"] == s["total"] and s["running"] == 0 and idle else False
        try:
            s = wait_for(driver, args.run_timeout, finished, "")
        except TimeoutException:
            raise TimeoutError(f"cells not finished within {args.run_timeout:.0f} s: {last.get('done')}/"
                               f"{last.get('total')} done, {last.get('running')} running")
        if s["errors"]:
            e = s["errors"][0]
            raise RuntimeError(f"cell {e['cell']} raised {e['ename']}: {e['evalue']}")
        ran_s = time.perf_counter() - t_run
        log(f"{s['done']}/{s['total']} code cells ran without error in {ran_s:.1f} s"
            + (f"; {s['widgets']} widget(s) displayed" if api else ""))
        ran = s
        driver.save_screenshot(str(out / "ran_page.png"))

    with steps.step(f"{stem}: find the first widget and its output"):
        if api and not ran["widgets"]:
            raise RuntimeError("the notebook ran but displayed no ipywidgets widget")
        try:
            found = wait_for(driver, T, lambda d: d.execute_script(JS_FIRST_CONTROL), "")
        except TimeoutException:
            shown = driver.execute_script(
                "return Array.from(document.querySelectorAll('.jp-OutputArea-output'))"
                ".map(e => e.innerText.trim()).filter(t => /Error displaying widget|"
                "Box\\(|Slider\\(/.test(t)).slice(0, 2).join(' | ')")
            hint = f" (outputs show: {shown[:200]!r}: is the widget manager installed?)" if shown else ""
            raise TimeoutError(f"no widget control with an Output shown within {T:.0f} s{hint}")
        control, box, kind = found["control"], found["box"], found["kind"]
        label = found["label"] or "(no description)"

        def rendered(d):
            sig = d.execute_script(JS_SIGNATURE, box)
            if sig["errored"]:
                raise RuntimeError("the widget shows 'Error displaying widget'")
            return sig if (sig["images"] or sig["text"]) else False
        before = wait_for(driver, T, rendered, "the widget Output stayed empty")
        value0 = driver.execute_script(JS_CONTROL_VALUE, control, kind)
        log(f"first widget: {kind} {label!r} at {value0}; output {len(before['images'])} image(s), "
            f"digest {image_digest(before)}")
        save_screens(driver, box, out, "before")

    with steps.step(f"{stem}: move the first widget"):
        how = move_control(driver, control, kind)
        value1 = driver.execute_script(JS_CONTROL_VALUE, control, kind)
        log(f"{kind} {label!r} moved {value0} -> {value1} ({how})")

    with steps.step(f"{stem}: wait for the output to change"):
        try:
            after = wait_for(driver, T, lambda d: (lambda s: s if output_changed(before, s) else False)(
                d.execute_script(JS_SIGNATURE, box)), "")
        except TimeoutException:
            raise AssertionError(f"the widget output did not change within {T:.0f} s after "
                                 f"moving the {kind} {label!r} {value0} -> {value1}")
        log(f"output changed: digest {image_digest(before)} -> {image_digest(after)}")
        save_screens(driver, box, out, "after")
    return {"notebook": name, "kind": kind, "widget": label, "from": value0, "to": value1,
            "before": image_digest(before), "after": image_digest(after),
            "run_s": round(ran_s, 1)}


def shutdown_kernels(lab: JupyterLab):
    """Shut down every session's kernel (between notebooks: one kernel at a time)."""
    for s in lab.api("/api/sessions") or []:
        with contextlib.suppress(Exception):
            lab.api(f"/api/sessions/{s['id']}", method="DELETE", timeout=10.0)
    for k in lab.api("/api/kernels") or []:
        with contextlib.suppress(Exception):
            lab.api(f"/api/kernels/{k['id']}", method="DELETE", timeout=10.0)


def run_check(args, steps: Steps, tmp: Path, cleanup: list) -> list[dict]:
    """Check every notebook of ``args.notebooks`` in one JupyterLab and one browser.

    Returns one dict per notebook: its result (see :func:`check_notebook`) or
    ``{"notebook", "failed": step, "message"}``. A failing notebook does not stop
    the others.
    """
    out = args.out
    T = args.timeout
    with steps.step("copy notebook"):
        out.mkdir(parents=True, exist_ok=True)
        root = tmp / "root"
        names = []
        for src in args.notebooks:
            nb = copy_notebook(src, root)
            names.append(nb.name)
        log(f"{len(names)} notebook(s) copied to {root}")

    with steps.step("start JupyterLab"):
        lab = JupyterLab(root, tmp / "state", out / "jupyterlab.log",
                         extra_path=sorted({str(Path(s).resolve().parent) for s in args.notebooks}))
        cleanup.append(("JupyterLab", lab.stop))
        lab.start()
        status = lab.wait_ready(T)
        log(f"JupyterLab on {lab.base} (pid {lab.proc.pid}), started {status.get('started')}")

    with steps.step("start headless Chromium"):
        driver = start_browser(args, tmp / "chrome-profile", out)
        cleanup.insert(0, ("browser", lambda: quit_browser(driver)))
    cleanup.insert(0, ("browser console log", lambda: save_console(driver, out)))

    results = []
    for name in names:
        stem = Path(name).stem
        t0 = time.perf_counter()
        try:
            r = check_notebook(driver, lab, args, name, steps, out / stem)
            r["seconds"] = round(time.perf_counter() - t0, 1)
            log(f"{stem}: OK in {r['seconds']:.1f} s")
        except CheckFailed as e:
            with contextlib.suppress(Exception):
                driver.save_screenshot(str(out / stem / "failure_page.png"))
            log(f"{stem}: FAILED at step '{e.step}': {e.message}")
            r = {"notebook": name, "failed": e.step, "message": e.message,
                 "seconds": round(time.perf_counter() - t0, 1)}
        results.append(r)
        with contextlib.suppress(Exception):
            shutdown_kernels(lab)
    return results


def format_results(results) -> str:
    """One line per notebook: OK (widget moved, seconds) or FAILED (step, message)."""
    lines = []
    for r in results:
        stem = Path(r["notebook"]).stem
        if "failed" in r:
            lines.append(f"  FAILED {stem:<32} {r['seconds']:6.1f} s  at '{r['failed']}': {r['message']}")
        else:
            lines.append(f"  ok     {stem:<32} {r['seconds']:6.1f} s  cells {r['run_s']:5.1f} s; {r['kind']} "
                         f"{r['widget']!r} {r['from']} -> {r['to']}: output {r['before']} -> {r['after']}")
    return "\n".join(lines)


def _kernel_idle(lab: JupyterLab) -> bool:
    try:
        kernels = lab.api("/api/kernels")
    except Exception:  # noqa: BLE001
        return False
    return bool(kernels) and all(k.get("execution_state") == "idle" for k in kernels)


def run_all_via_menu(driver, timeout):
    from selenium.webdriver.common.by import By

    nb = driver.find_element(By.CSS_SELECTOR, ".jp-NotebookPanel:not(.lm-mod-hidden) .jp-Notebook")
    nb.click()
    menu = wait_for(driver, timeout, lambda d: d.find_element(
        By.XPATH, "//li[contains(@class,'lm-MenuBar-item')][.//*[normalize-space(text())='Run']]"),
        "menu 'Run' not found")
    menu.click()
    item = wait_for(driver, timeout, lambda d: d.find_element(
        By.XPATH, "//li[contains(@class,'lm-Menu-item')][.//*[normalize-space(text())='Run All Cells']]"),
        "menu item 'Run All Cells' not found")
    item.click()


def _driver_alive(driver) -> bool:
    proc = getattr(getattr(driver, "service", None), "process", None)
    return proc is not None and proc.poll() is None


def quit_browser(driver):
    """Quit Chromium and chromedriver; kill chromedriver's session if that fails."""
    proc = getattr(getattr(driver, "service", None), "process", None)
    pgid = getattr(driver, "_check_pgid", None)
    try:
        if _driver_alive(driver):
            driver.quit()
    finally:
        if pgid:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pgid, signal.SIGKILL)   # chromium processes left behind, if any
        if proc is not None:
            with contextlib.suppress(Exception):
                proc.wait(timeout=5)


def save_console(driver, out: Path):
    if not _driver_alive(driver):
        return
    try:
        entries = driver.get_log("browser")
    except Exception:  # noqa: BLE001
        return
    with open(out / "browser_console.log", "w") as f:
        for e in entries:
            f.write(f"{e.get('level')} {e.get('message')}\n")


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv=None) -> int:
    args = parse_args(argv)
    args.notebooks = [p.resolve() if p.exists() else p for p in args.notebooks]
    args.out = args.out.resolve()
    # Ctrl-C and SIGTERM raise KeyboardInterrupt, also when started with SIGINT
    # ignored (a background job of a non-interactive shell), so cleanup runs.
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    steps = Steps()
    cleanup: list = []
    tmp = Path(tempfile.mkdtemp(prefix="browser-check-"))
    code = 1
    try:
        results = run_check(args, steps, tmp, cleanup)
        bad = [r for r in results if "failed" in r]
        log(f"{len(results) - len(bad)}/{len(results)} notebooks ran without error and their first "
            f"widget changed its output; screenshots in {args.out}/<notebook>/\n" + format_results(results))
        if bad:
            log(f"FAILED: {', '.join(Path(r['notebook']).stem for r in bad)}")
        code = 1 if bad else 0
    except CheckFailed as e:
        log(f"FAILED at step '{e.step}': {e.message}")
    except KeyboardInterrupt:
        log("interrupted")
        code = 130
    finally:
        # Ignore further Ctrl-C/SIGTERM while shutting down.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        t = time.perf_counter()
        for what, fn in cleanup:
            try:
                fn()
            except Exception as e:  # noqa: BLE001
                log(f"could not stop {what}: {e}")
        if args.keep_tmp:
            log(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
        steps.records.append(("shut down browser and JupyterLab", time.perf_counter() - t))
        log("timings:\n" + steps.report())
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)
    return code


if __name__ == "__main__":
    sys.exit(main())
