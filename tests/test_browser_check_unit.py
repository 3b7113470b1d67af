"""Unit tests of the pure parts of ``tests/browser_check.py`` (no browser, no server).

The end-to-end check itself is ``make test-browser``; these tests cover its
argument parsing, port and token picking, the notebook copy, the JupyterLab
command line and environment, the binary lookup and the output comparison,
and that the fixture notebook is what the check expects.
"""

import importlib.util
import os
import socket
import sys
from pathlib import Path

import nbformat
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SCRIPT = HERE / "browser_check.py"
FIXTURE = HERE / "browser" / "widget_fixture.ipynb"


@pytest.fixture(scope="module")
def bc():
    spec = importlib.util.spec_from_file_location("browser_check", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_script_is_not_collected_by_pytest():
    assert not SCRIPT.name.startswith("test_")
    assert not any(p.name.startswith("test_") for p in (HERE / "browser").iterdir())


def test_import_needs_no_selenium():
    # selenium is imported only when the browser starts, so --help and these
    # tests work without it: no module-level selenium import.
    import ast

    tree = ast.parse(SCRIPT.read_text())
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = [a.name for n in top for a in n.names] + [n.module or "" for n in top
                                                      if isinstance(n, ast.ImportFrom)]
    assert names and not any(x.startswith("selenium") for x in names)


def test_defaults(bc):
    a = bc.parse_args([])
    # every teaching notebook, in order
    assert a.notebooks == sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.ipynb"))
    assert len(a.notebooks) == 7 and a.notebooks[0].name.startswith("01_")
    assert a.run_timeout == 300.0
    assert a.out == Path("out") / "browser"
    assert a.timeout == 120.0
    assert a.run_via == "api"
    assert a.window == (1400, 1000)
    assert a.chromium is None and a.chromedriver is None


def test_options(bc):
    a = bc.parse_args(["--notebook", "x.ipynb", "--out", "o", "--timeout", "7.5",
                       "--run-via", "menu", "--window-size", "800x600", "--notebook", "y.ipynb",
                       "--run-timeout", "60"])
    assert (a.notebooks, a.out, a.timeout, a.run_via, a.window, a.run_timeout) == \
        ([Path("x.ipynb"), Path("y.ipynb")], Path("o"), 7.5, "menu", (800, 600), 60.0)


@pytest.mark.parametrize("argv", [["--timeout", "0"], ["--timeout", "-3"], ["--timeout", "abc"],
                                  ["--run-timeout", "0"],
                                  ["--run-via", "keyboard"], ["--window-size", "big"],
                                  ["--window-size", "100,100"], ["--bogus"]])
def test_bad_options_exit_2(bc, argv, capsys):
    with pytest.raises(SystemExit) as e:
        bc.parse_args(argv)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_parse_window_size(bc):
    assert bc.parse_window_size("1400,1000") == (1400, 1000)
    assert bc.parse_window_size("1024X768") == (1024, 768)
    for bad in ("1400", "1,2,3", "a,b", "150,900"):
        with pytest.raises(ValueError):
            bc.parse_window_size(bad)


def test_free_port_is_bindable(bc):
    port = bc.free_port()
    assert 1024 <= port <= 65535
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_token_random_hex(bc):
    t1, t2 = bc.new_token(), bc.new_token()
    assert t1 != t2 and len(t1) == 48
    int(t1, 16)


def _nb_with_outputs():
    nb = nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_markdown_cell("# t"),
        nbformat.v4.new_code_cell("1 + 1", execution_count=3,
                                  outputs=[nbformat.v4.new_output("execute_result", {"text/plain": "2"},
                                                                  execution_count=3)])])
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": {}}}
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def test_copy_notebook_strips_outputs_and_leaves_source(bc, tmp_path):
    src = tmp_path / "src" / "my nb.ipynb"
    src.parent.mkdir()
    nbformat.write(_nb_with_outputs(), src)
    before = src.read_bytes()
    dest = bc.copy_notebook(src, tmp_path / "root")
    assert dest == tmp_path / "root" / "my nb.ipynb"
    assert src.read_bytes() == before                    # the original is untouched
    nb = nbformat.read(dest, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code[0].source == "1 + 1"
    assert code[0].outputs == [] and code[0].execution_count is None
    assert "widgets" not in nb.metadata
    assert nb.metadata["kernelspec"]["name"] == "python3"
    assert [c.cell_type for c in nb.cells] == ["markdown", "code"]


def test_copy_notebook_errors(bc, tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        bc.copy_notebook(tmp_path / "nope.ipynb", tmp_path / "r")
    txt = tmp_path / "a.txt"
    txt.write_text("x")
    with pytest.raises(ValueError, match="not a notebook"):
        bc.copy_notebook(txt, tmp_path / "r")
    broken = tmp_path / "b.ipynb"
    broken.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read"):
        bc.copy_notebook(broken, tmp_path / "r")


def test_lab_url_quotes_path(bc):
    url = bc.lab_url(8888, "my nb.ipynb", "abc")
    assert url == "http://127.0.0.1:8888/lab/tree/my%20nb.ipynb?token=abc"


def test_jupyter_command(bc, tmp_path):
    cmd = bc.jupyter_command(5555, "tok", tmp_path, python="/v/bin/python", as_root=False)
    assert cmd[:3] == ["/v/bin/python", "-m", "jupyterlab"]
    for flag in ("--no-browser", "--ip=127.0.0.1", "--port=5555", "--port-retries=0",
                 "--IdentityProvider.token=tok", f"--ServerApp.root_dir={tmp_path}",
                 "--LabApp.expose_app_in_browser=True"):
        assert flag in cmd
    assert "--allow-root" not in cmd
    assert "--allow-root" in bc.jupyter_command(5555, "tok", tmp_path, as_root=True)
    # Default python is this interpreter (the venv's when run with .venv/bin/python).
    assert bc.jupyter_command(1, "t", tmp_path)[0] == sys.executable


def test_jupyter_env_isolates_state(bc, tmp_path):
    env = bc.jupyter_env(tmp_path, environ={"PATH": "/usr/bin", "JUPYTER_TOKEN": "leak",
                                            "HOME": "/root"}, python="/v/bin/python")
    for var in ("JUPYTER_CONFIG_DIR", "JUPYTER_RUNTIME_DIR", "JUPYTERLAB_SETTINGS_DIR",
                "JUPYTERLAB_WORKSPACES_DIR", "IPYTHONDIR"):
        assert Path(env[var]).parent == tmp_path
    assert env["PATH"].split(os.pathsep)[:2] == ["/v/bin", "/usr/bin"]
    assert "JUPYTER_TOKEN" not in env and env["HOME"] == "/root"


def test_write_lab_settings(bc, tmp_path):
    import json

    paths = bc.write_lab_settings(tmp_path)
    tracker = tmp_path / "@jupyterlab" / "notebook-extension" / "tracker.jupyterlab-settings"
    assert tracker in paths
    assert json.loads(tracker.read_text()) == {"windowingMode": "none"}


def test_find_executable(bc, tmp_path):
    exe = tmp_path / "chromium"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    notexe = tmp_path / "plain"
    notexe.write_text("")
    which = {"chromium-browser": "/opt/chromium-browser"}.get
    assert bc.find_executable(None, [str(exe)], ["chromium"], which=which) == str(exe)
    assert bc.find_executable(None, [str(tmp_path / "missing"), str(notexe)],
                              ["chromium", "chromium-browser"], which=which) == "/opt/chromium-browser"
    assert bc.find_executable(None, [str(tmp_path / "missing")], ["nothing"], which=which) is None
    assert bc.find_executable(str(exe), [], [], which=which) == str(exe)
    assert bc.find_executable("chromium-browser", ["/x"], [], which=which) == "/opt/chromium-browser"


def test_output_changed(bc):
    a = {"images": ["data:image/png;base64,AAA"], "text": ""}
    b = {"images": ["data:image/png;base64,BBB"], "text": ""}
    assert bc.output_changed(a, b)
    assert not bc.output_changed(a, dict(a))
    assert not bc.output_changed(a, {"images": [], "text": "  "})        # cleared, not changed
    assert bc.output_changed({"images": [], "text": "x = 1"}, {"images": [], "text": "x = 2"})
    assert bc.image_digest(a) != bc.image_digest(b)
    assert bc.image_digest(a) == bc.image_digest(dict(a))


def test_error_text_drops_selenium_stacktrace(bc):
    class FakeWebDriverError(Exception):
        msg = "invalid session id\nStacktrace:\n#0 0x1 <unknown>"
    assert bc.error_text(FakeWebDriverError()) == "invalid session id"
    assert bc.error_text(ValueError("  boom ")) == "boom"
    assert bc.error_text(TimeoutError()) == "(no message)"


def test_steps_name_the_failed_step(bc):
    steps = bc.Steps()
    with steps.step("first"):
        pass
    with pytest.raises(bc.CheckFailed) as e:
        with steps.step("second"):
            raise ZeroDivisionError("division by zero")
    assert e.value.step == "second"
    assert "ZeroDivisionError: division by zero" in e.value.message
    assert [n for n, _ in steps.records] == ["first", "second"]
    assert "total" in steps.report()
    with pytest.raises(KeyboardInterrupt):           # Ctrl-C is not turned into a failure
        with steps.step("third"):
            raise KeyboardInterrupt


def test_missing_notebook_fails_with_step_name(bc, tmp_path, capsys):
    code = bc.main(["--notebook", str(tmp_path / "none.ipynb"), "--out", str(tmp_path / "o")])
    assert code == 1
    out = capsys.readouterr().out
    assert "FAILED at step 'copy notebook'" in out and "not found" in out


def test_fixture_notebook(bc):
    nb = nbformat.read(FIXTURE, as_version=4)
    nbformat.validate(nb)
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "coursework import Explorer" in code and "IntSlider" in code
    assert "%matplotlib inline" in code
    assert nb.metadata["kernelspec"]["name"] == "python3"
    for c in nb.cells:
        if c.cell_type == "code":
            assert not c.outputs and c.execution_count is None


def test_fixture_render_changes_with_the_slider():
    """The fixture's Explorer, without a kernel: moving k changes the figure."""
    import matplotlib

    matplotlib.use("Agg")
    nb = nbformat.read(FIXTURE, as_version=4)
    ns: dict = {}
    for c in nb.cells:
        if c.cell_type == "code":
            src = "\n".join(s for s in c.source.splitlines() if not s.startswith("%"))
            exec(compile(src, str(FIXTURE), "exec"), ns)
    ex = ns["ex"]
    sig, calls = ex.last_signature, ex.calls
    ex.controls["k"].value = 2
    assert ex.calls == calls + 1 and ex.last_signature != sig
    assert ex.last.axes[0].get_title() == "sin(2 x)"


def test_jupyter_env_puts_the_notebooks_folder_on_pythonpath(bc, tmp_path):
    env = bc.jupyter_env(tmp_path, environ={"PATH": "/bin", "PYTHONPATH": "/old"},
                         pythonpath=[ROOT / "notebooks"])
    assert env["PYTHONPATH"] == str(ROOT / "notebooks") + os.pathsep + "/old"
    assert "PYTHONPATH" not in bc.jupyter_env(tmp_path, environ={"PATH": "/bin"})


def test_format_results(bc):
    text = bc.format_results([
        {"notebook": "01_a.ipynb", "seconds": 12.0, "run_s": 8.0, "kind": "slider", "widget": "k",
         "from": "1", "to": "2", "before": "aaa", "after": "bbb"},
        {"notebook": "02_b.ipynb", "seconds": 3.0, "failed": "02_b: run all cells",
         "message": "RuntimeError: cell 4 raised NameError: x"}])
    ok, bad = text.splitlines()
    assert ok.split()[:2] == ["ok", "01_a"] and "slider 'k' 1 -> 2" in ok
    assert bad.split()[:2] == ["FAILED", "02_b"] and "cell 4 raised NameError" in bad


def test_default_notebooks(bc, tmp_path):
    for n in ("02_b.ipynb", "01_a.ipynb", "notes.ipynb", "1_x.ipynb"):
        (tmp_path / n).write_text("{}")
    assert [p.name for p in bc.default_notebooks(tmp_path)] == ["01_a.ipynb", "02_b.ipynb"]
