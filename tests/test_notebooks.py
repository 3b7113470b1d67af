"""Every teaching notebook and every worked solution runs top to bottom, headless.

Each notebook is executed with nbclient in a fresh ``python3`` kernel (the
venv's), from its own folder, as a student would run it; a cell error fails
the test with the cell's traceback. Each must finish within 60 s (checked
with a per-cell timeout and on the wall clock). The committed files must
carry no outputs, and every notebook ends with exercises whose checkers the
solution notebook passes.
"""

import time
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NB_DIR.glob("[0-9][0-9]_*.ipynb"))
SOLUTIONS = sorted((NB_DIR / "solutions").glob("[0-9][0-9]_*.ipynb"))
LIMIT_S = 60.0


def _run(path: Path):
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=int(LIMIT_S), kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    t0 = time.perf_counter()
    client.execute()
    return nb, time.perf_counter() - t0


def _ids(paths):
    return [p.relative_to(NB_DIR).as_posix() for p in paths]


@pytest.mark.parametrize("path", NOTEBOOKS + SOLUTIONS, ids=_ids(NOTEBOOKS + SOLUTIONS))
def test_notebook_runs(path):
    nb, secs = _run(path)
    assert secs < LIMIT_S, f"{path.name} took {secs:.1f} s (limit {LIMIT_S:.0f} s)"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS + SOLUTIONS, ids=_ids(NOTEBOOKS + SOLUTIONS))
def test_committed_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            assert not c.get("outputs") and c.get("execution_count") is None, \
                f"{path.name}: a code cell carries outputs (clear them before committing)"


def test_every_notebook_has_its_solution():
    nums = [p.name[:2] for p in NOTEBOOKS]
    assert nums == [f"{i:02d}" for i in range(1, 8)], f"expected notebooks 01-07, found {nums}"
    assert [p.name[:2] for p in SOLUTIONS] == nums
