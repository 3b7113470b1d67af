"""The notebooks that ``make demo`` renders (``out/notebooks/*.html``) work without network.

A small notebook with inline and display equations and a widget (a slider and
an ``Output`` showing a matplotlib figure) is executed and rendered by the main
job's own code (:func:`needleloc.mainjob.run_notebooks`), then

- the HTML is checked to load nothing from the network (MathJax from the
  ``mathjax/`` folder copied beside it, no widget-manager script, each widget
  replaced by a snapshot of its output), and
- it is opened in headless Chromium with the network switched off (DevTools
  offline mode, and every host name resolving to nothing): the equations must be
  typeset by MathJax (its output elements present, no raw TeX shown) and the
  widget area must show its image.

The browser part is skipped when Debian's ``chromium`` / ``chromium-driver`` are
missing (``.ci/run`` installs them), like ``make test-browser``. A few seconds.
"""

import importlib.util
import re
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from needleloc import mainjob

ROOT = Path(__file__).resolve().parents[1]

WIDGET_CELL = """\
%matplotlib inline
import ipywidgets as w
import matplotlib.pyplot as plt

k = w.IntSlider(value=3, min=1, max=9, description="k")
out = w.Output()
with out:
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1], [0, k.value])
    plt.show()
w.VBox([k, out])"""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("offline")
    nbs = d / "nbs"
    nbs.mkdir()
    nb = new_notebook(cells=[
        new_markdown_cell("# Offline fixture\n\nInline $a^2 + b^2 = c^2$ and displayed\n\n"
                          "$$\\lambda = \\frac{c}{f}$$\n\n"
                          "$$ \\operatorname{Re}\\{g\\} = \\exp\\left(-\\frac{x'^2 + y'^2}{2\\sigma^2}\\right)"
                          " \\tag{8} $$"),
        new_code_cell(WIDGET_CELL)],
        metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
    nbformat.write(nb, nbs / "01_offline.ipynb")
    recs = mainjob.run_notebooks(d / "html", nbs)
    assert recs[0]["ok"], recs[0]["error"]
    return Path(recs[0]["html"])


def test_html_loads_nothing_from_the_network(rendered):
    text = rendered.read_text()
    # no script, stylesheet or image from a URL (mermaid is imported only for mermaid diagrams)
    assert not re.search(r"""<(script|link|img)\b[^>]*(src|href)=["']?(https?:)?//""", text)
    assert 'src="mathjax/MathJax.js?config=' in text
    assert 'webFont: "STIX-Web"' in text.split('src="mathjax/MathJax.js')[0]     # configured before it loads
    assert (rendered.parent / "mathjax" / "MathJax.js").is_file()
    assert (rendered.parent / "mathjax" / "config" / "TeX-AMS-MML_HTMLorMML-full.js").is_file()
    # the widget is a snapshot of its output, no widget manager and no saved state
    assert 'class="widget-snapshot"' in text and "k = 3" in text
    assert "data:image/png;base64," in text
    assert "application/vnd.jupyter.widget-state+json" not in text
    assert "embed-amd" not in text and "html-manager" not in text


def test_snapshot_of_a_widget_state():
    state = {"box": {"model_name": "VBoxModel", "state": {"children": ["IPY_MODEL_s", "IPY_MODEL_o"]}},
             "s": {"model_name": "FloatSliderModel", "state": {"description": "sigma", "value": 2.5}},
             "o": {"model_name": "OutputModel", "state": {"outputs": [
                 {"output_type": "stream", "name": "stdout", "text": "hello <b>"},
                 {"output_type": "display_data", "data": {"image/png": "AAAA\n"}, "metadata": {}}]}}}
    html = mainjob.widget_snapshot_html("box", state)
    assert "sigma = 2.5" in html and "hello &lt;b&gt;" in html
    assert '<img alt="widget output" src="data:image/png;base64,AAAA">' in html
    assert mainjob.widget_snapshot_html("missing", state) is None


def _bc():
    spec = importlib.util.spec_from_file_location("browser_check", ROOT / "tests" / "browser_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_offline_in_headless_chromium(rendered, tmp_path):
    bc = _bc()
    chromium = bc.find_executable(None, bc.CHROMIUM_CANDIDATES, bc.CHROMIUM_NAMES)
    driver_path = bc.find_executable(None, bc.DRIVER_CANDIDATES, bc.DRIVER_NAMES)
    if not (chromium and driver_path):
        pytest.skip(f"chromium / chromedriver not found; {bc.INSTALL_HINT}")
    pytest.importorskip("selenium")
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.support.ui import WebDriverWait

    opts = Options()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
              "--window-size=1200,900", "--no-first-run", "--disable-extensions",
              "--disable-background-networking", f"--user-data-dir={tmp_path / 'profile'}",
              # the network off: no host name resolves, no proxy answers
              "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
              ):
        opts.add_argument(a)
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=opts)
    try:
        driver.set_network_conditions(offline=True, latency=0, download_throughput=0, upload_throughput=0)
        driver.set_page_load_timeout(60)
        driver.get(rendered.resolve().as_uri())

        def typeset(d):
            return d.execute_script(
                "if (!window.MathJax || !MathJax.Hub) return false;"
                "const n = document.querySelectorAll('.MathJax, .MathJax_CHTML, .MathJax_SVG, "
                ".MathJax_Display').length;"
                "return n >= 3 && !document.getElementById('MathJax_Message')?.innerText.includes('Loading')"
                " ? n : false;")
        n = WebDriverWait(driver, 30, poll_frequency=0.2).until(
            typeset, "MathJax did not typeset the equations (offline)")
        md = driver.execute_script(
            "return Array.from(document.querySelectorAll('.jp-RenderedMarkdown, .jp-MarkdownOutput'))"
            ".map(e => e.innerText).join('\\n');")
        assert "\\frac" not in md and "$$" not in md and "$a^2" not in md, md
        assert "Math Processing Error" not in md, md
        # the package ships the STIX-Web fonts only: MathJax must use them (with its default,
        # TeX, primes vanish and stretchy delimiters fail)
        font = driver.execute_script("const o = MathJax.OutputJax['HTML-CSS']; "
                                     "return o ? [o.fontInUse, !!o.webFonts || o.allowWebFonts] : null;")
        assert font and font[0] == "STIX-Web", font
        assert driver.execute_script("return document.querySelectorAll('.MathJax_Display').length") >= 1
        img = driver.execute_script(
            "const i = document.querySelector('.widget-snapshot img');"
            "return i && i.complete ? [i.naturalWidth, i.naturalHeight] : null;")
        assert img and img[0] > 50 and img[1] > 50, img
        caption = driver.execute_script(
            "return document.querySelector('.widget-snapshot-caption').innerText;")
        assert "k = 3" in caption
        driver.save_screenshot(str(tmp_path / "offline.png"))
        assert n >= 2
    finally:
        driver.quit()
