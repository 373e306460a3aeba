"""The committed documents: every relative link resolves, every figure in docs/ is listed."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")
DOCUMENTS = sorted(
    [ROOT / "README.md", ROOT / "docs" / "README.md", ROOT / "benchmarks" / "RESULTS.md",
     *(ROOT / "benchmarks" / "output").glob("*/*.md"),
     *(ROOT / "benchmarks" / "archive").glob("*.md")])


def relative_links(text: str) -> list[str]:
    """Link targets of a markdown text that name a file of the tree (no URL, no anchor)."""
    targets = (m.group(1).split("#")[0] for m in LINK.finditer(text))
    return [t for t in targets if t and "://" not in t and not t.startswith("mailto:")]


def test_relative_links_find_the_links_of_images_and_files_only():
    text = "![a](x/b.png) [c](../d.md#s) [e](https://f.org/g.png) [h](#anchor) `[i](j k)`"
    assert relative_links(text) == ["x/b.png", "../d.md"]


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_of_a_document_resolves(document):
    missing = [t for t in relative_links(document.read_text())
               if not (document.parent / t).exists()]
    assert not missing, f"{document.relative_to(ROOT)} links files that do not exist: {missing}"


def test_every_figure_in_docs_says_what_draws_it():
    listed = (ROOT / "docs" / "README.md").read_text()
    unlisted = [p.name for p in (ROOT / "docs").glob("*.png") if f"`{p.name}`" not in listed]
    assert not unlisted, f"docs/README.md does not say what draws {unlisted}"
