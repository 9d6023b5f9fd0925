"""The README and docs/ stay true to each other (issue 26 #1): every page a page names exists, and
every section it names by its title ("README, "On a real base"", "`design.md`, "Dead ends"") is a
heading (or a bold or italic lead) of that page."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

#: `docs/x.md` / `x.md` (in backticks) or README, then optionally ', "Section"'
REF = re.compile(r'(?:`((?:docs/)?[\w.-]+\.md)`|\b(README))(?:,? "([^"]{3,60})")?')
#: see "Section" with no page: a section of the page itself
SELF = re.compile(r'\(see "([^"]{3,60})"\)|"([^"]{3,60})" (?:above|below)\b')
#: files the tools write (hil.timing's report.md), named in the text, not pages of the docs
OUTPUTS = {"report.md"}


def _target(page: Path, name: str) -> Path | None:
    if name == "README":
        return ROOT / "README.md"
    for base in (page.parent, ROOT, ROOT / "docs"):
        if (base / name).exists():
            return base / name
    return None


def _has_section(page: Path, title: str) -> bool:
    text = page.read_text(encoding="utf-8")
    t = re.escape(title)
    return bool(re.search(rf"^#+ {t}", text, re.M) or re.search(rf"\*\*{t}|\*{t}\*|^- \*{t}", text, re.M))


def refs(page: Path):
    text = page.read_text(encoding="utf-8")
    for m in REF.finditer(text):
        if (m.group(1) or m.group(2)) not in OUTPUTS:
            yield m.group(1) or m.group(2), m.group(3)
    for m in SELF.finditer(text):
        yield page.name if page.name != "README.md" else "README", m.group(1) or m.group(2)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_page_and_section_named_exists(page):
    bad = []
    for name, section in refs(page):
        target = _target(page, name)
        if target is None:
            bad.append(f"{name}: no such page")
        elif section and not _has_section(target, section):
            bad.append(f'{name}, "{section}": no such section')
    assert not bad, f"{page.name}: " + "; ".join(sorted(set(bad)))


def test_the_check_sees_a_missing_page_and_a_missing_section(tmp_path):
    """The check above can fail."""
    p = tmp_path / "x.md"
    p.write_text('See `nowhere.md` and README, "No such heading here".\n')
    found = list(refs(p))
    assert ("nowhere.md", None) in found and ("README", "No such heading here") in found
    assert _target(p, "nowhere.md") is None and not _has_section(ROOT / "README.md", "No such heading here")
    assert _has_section(ROOT / "README.md", "On a real base")


def test_the_readme_is_a_guide_not_a_log():
    """A user's guide of a few hundred lines; the design and the measurements live in docs/."""
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= 600, f"README.md has {n} lines"
