"""Citations of the source's errors point to docs/errata.md, and every cited item exists.

The old text cited a "SPEC.md" that is not in the repository ("SPEC item 5",
"SPEC section 1"); the project's own list is ``docs/errata.md`` (conventions
C1-C5, errata E1-E12), cited as ``errata E5`` and ``conventions C1``.
"""

import json
import re
from pathlib import Path

import pytest

from phantomkit.cli import main as phantomkit_main

ROOT = Path(__file__).resolve().parent.parent
ERRATA = ROOT / "docs" / "errata.md"

#: Files allowed to still say "SPEC" (none: every citation points to docs/errata.md; a
#: file listed here must exist, see test_allow_list_names_existing_files).
NOT_YET_FIXED = frozenset()

TEXT_SUFFIXES = (".py", ".ipynb", ".md", ".csv", ".json", ".txt")


def _text_files(*tops):
    for top in tops:
        for p in sorted((ROOT / top).rglob("*")):
            if p.is_file() and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts:
                yield p


def _rel(p):
    return p.relative_to(ROOT).as_posix()


# "errata E5", "Errata E10:", "errata E3, E4, E6", "errata E1-E4", "errata E1, E2 and E4",
# "erratum E7"; "conventions C1", "(C1 of docs/errata.md)".
_ERRATA_CITE = re.compile(r"\b[Ee]rrat(?:a|um)\s+(E\d+(?:\s*(?:,|-|and)\s*E\d+)*)")
_CONV_CITE = re.compile(r"\b[Cc]onventions?\s+(C\d+(?:\s*(?:,|-|and)\s*C\d+)*)|\((C\d+) of docs/errata\.md\)")


def _expand(group, letter):
    """'E1-E4' -> E1, E2, E3, E4; 'E3, E4 and E6' -> E3, E4, E6."""
    out = set()
    for part in re.split(r"\s*(?:,|and)\s*", group):
        if "-" in part:
            lo, hi = (int(s.strip()[1:]) for s in part.split("-"))
            out |= {f"{letter}{i}" for i in range(lo, hi + 1)}
        elif part.strip():
            out.add(part.strip())
    return out


def cited_items(text):
    """The erratum and convention ids that ``text`` cites."""
    ids = set()
    for m in _ERRATA_CITE.finditer(text):
        ids |= _expand(m.group(1), "E")
    for m in _CONV_CITE.finditer(text):
        ids |= _expand(m.group(1) or m.group(2), "C")
    return ids


def defined_items():
    """The ids docs/errata.md defines, as its bold list heads ``- **E5 ...**``."""
    return set(re.findall(r"^- \*\*([CE]\d+)\b", ERRATA.read_text(), flags=re.M))


def test_errata_document_numbers_c1_c5_and_e1_e12():
    assert defined_items() == {f"C{i}" for i in range(1, 6)} | {f"E{i}" for i in range(1, 13)}


def test_citation_parser_on_written_examples():
    assert cited_items("(errata E5)") == {"E5"}
    assert cited_items("errata E1-E4 of docs/errata.md") == {"E1", "E2", "E3", "E4"}
    assert cited_items("the check numbers\nof errata E1, E2 and E4") == {"E1", "E2", "E4"}
    assert cited_items("Errata E10: per beaker") == {"E10"}
    assert cited_items("Conventions (C1 of docs/errata.md)") == {"C1"}
    assert cited_items("angle (conventions C3)") == {"C3"}
    assert cited_items("Xeon E5-2620, thesis eq. 5") == set()   # not a citation


def test_no_spec_citation_left_in_packages_and_notebooks():
    found = []
    for p in _text_files("phantomkit", "needleloc", "notebooks"):
        if _rel(p) in NOT_YET_FIXED:
            continue
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if "SPEC" in line:
                found.append(f"{_rel(p)}:{i}: {line.strip()[:100]}")
    assert not found, "cite docs/errata.md (errata EN, conventions CN) instead:\n" + "\n".join(found)


def test_allow_list_names_existing_files():
    missing = [f for f in NOT_YET_FIXED if not (ROOT / f).is_file()]
    assert not missing


@pytest.mark.parametrize("top", ["phantomkit", "needleloc", "notebooks", "tests", "docs"])
def test_every_cited_item_exists(top):
    defined = defined_items()
    bad = []
    for p in _text_files(top):
        if p == Path(__file__):
            continue
        text = p.read_text(encoding="utf-8")
        if p.suffix == ".ipynb":
            text = "\n".join("".join(c["source"]) for c in json.loads(text)["cells"])
        bad += [f"{_rel(p)}: {i}" for i in sorted(cited_items(text) - defined)]
    assert not bad, bad


def test_package_cites_errata_where_the_source_errs():
    # a few known places, each with the erratum its subject belongs to
    for rel, item in [("phantomkit/ethanol.py", "E5"), ("phantomkit/water.py", "E6"),
                      ("phantomkit/tank.py", "E4"), ("needleloc/gabor.py", "E7"),
                      ("needleloc/angle.py", "E8"), ("phantomkit/recipes.py", "E10")]:
        assert item in cited_items((ROOT / rel).read_text()), rel


def test_ethanol_command_prints_the_errata_citation(capsys):
    assert phantomkit_main(["ethanol", "--speed", "1560", "--temp-c", "25", "--volume", "1"]) == 0
    out = capsys.readouterr().out
    assert "SPEC" not in out
    assert "errata E5" in out and "docs/errata.md" in out
