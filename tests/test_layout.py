"""Teaching code lives beside the notebooks (notebooks/coursework), not in the libraries (issue 12)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = [ROOT / "phantomkit", ROOT / "needleloc", ROOT / "data"]
IMPORT = re.compile(r"^\s*(from|import)\s+(coursework|phantomkit\.teaching|needleloc\.teaching)\b", re.M)


def test_no_teaching_package_in_the_libraries():
    assert not (ROOT / "phantomkit" / "teaching").exists()
    assert not (ROOT / "needleloc" / "teaching").exists()
    assert (ROOT / "notebooks" / "coursework" / "__init__.py").is_file()


def test_library_never_imports_the_helper_package():
    bad = [f"{p.relative_to(ROOT)}: {m.group(0).strip()}"
           for d in LIBRARY for p in d.rglob("*.py") for m in IMPORT.finditer(p.read_text())]
    assert not bad, bad


def test_tests_import_the_helpers_as_the_notebooks_do():
    import coursework
    from coursework import gabor

    assert Path(coursework.__file__).resolve().parent == ROOT / "notebooks" / "coursework"
    assert coursework.DATA == ROOT / "data" and gabor.SAMPLES == ROOT / "data" / "samples"
