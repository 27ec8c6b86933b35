"""The documentation: README.md and docs/ link only to files inside the repository, the README stays
short, the licence and the citation file exist, and nothing points at files kept outside the repository."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"

# A markdown link or image: [text](target) or [text](target "title"); the target may be in <...>.
_LINK = re.compile(r"!?\[(?P<text>[^\]]*)\]\(\s*(?P<target><[^>]*>|[^)\s]+)(?:\s+\"[^\"]*\")?\s*\)")
_FENCE = re.compile(r"^(```|~~~).*?^\1[^\n]*$", re.S | re.M)
_INLINE_CODE = re.compile(r"`[^`\n]*`")


def _markdown_files():
    return [README] + sorted(DOCS.rglob("*.md"))


def _links(text):
    """The link targets of a markdown text, outside code blocks and inline code."""
    text = _FENCE.sub("", text)
    text = _INLINE_CODE.sub("", text)
    for m in _LINK.finditer(text):
        target = m.group("target").strip()
        if target.startswith("<") and target.endswith(">"):
            target = target[1:-1]
        yield target


def _is_external(target):
    return re.match(r"^(https?:|mailto:)", target, re.I) is not None


def test_the_link_parser_finds_links_and_skips_code():
    text = (
        "See [the model](docs/model.md#the-mdp) and ![a figure](<paper_figs/x y.png> \"t\").\n"
        "`[not](a-link.md)` and\n```\n[nor](this.md)\n```\n[web](https://example.org) [top](#top)\n"
    )
    assert list(_links(text)) == ["docs/model.md#the-mdp", "paper_figs/x y.png", "https://example.org", "#top"]


@pytest.mark.parametrize("path", _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(path):
    broken = []
    for target in _links(path.read_text(encoding="utf-8")):
        if _is_external(target) or target.startswith("#"):
            continue
        file_part = target.split("#", 1)[0].split("?", 1)[0]
        if not file_part:
            continue
        resolved = (path.parent / file_part).resolve()
        if ROOT not in resolved.parents and resolved != ROOT:
            broken.append(f"{target} (outside the repository)")
        elif not resolved.exists():
            broken.append(f"{target} (no such file)")
    assert not broken, f"{path.relative_to(ROOT)}: broken links: {broken}"


def test_the_readme_is_at_most_300_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 300, f"README.md has {n} lines; move the detail into docs/"


def test_the_readme_links_to_the_docs():
    targets = [t.split("#", 1)[0] for t in _links(README.read_text(encoding="utf-8"))]
    for page in ("docs/model.md", "docs/studies.md", "docs/methods.md", "docs/drl.md", "docs/results/index.md"):
        assert page in targets, f"README.md does not link to {page}"


def test_license_and_citation_exist():
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert "MIT License" in licence and "the moisac authors" in licence
    cff = (ROOT / "CITATION.cff").read_text(encoding="utf-8")
    assert "cff-version" in cff
    try:
        import yaml
    except ImportError:
        return
    data = yaml.safe_load(cff)
    assert data["cff-version"] == "1.2.0"
    assert data["title"] and data["authors"] and data["message"]
    paper = data.get("preferred-citation") or data["references"][0]
    assert paper["title"].startswith("Multi-objective Low-altitude IRS-assisted ISAC Optimization")
    assert len(paper["authors"]) >= 1


# Built from pieces, so that this file does not match itself.
_OUTSIDE = ("..", "/", "shared")
_FORBIDDEN = ("".join(_OUTSIDE), "shared" + "/" + "MODEL" + ".md", "shared" + "/" + "DESIGN" + ".md")
_SCANNED = ("README.md", "docs", "moisac", "solvers", "studies", "tests")
_TEXT_SUFFIXES = {".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".json", ".yaml", ".yml", ".csv", ".sh", ""}


def _scanned_files():
    for name in _SCANNED:
        p = ROOT / name
        if p.is_file():
            yield p
            continue
        for f in sorted(p.rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts and f.suffix in _TEXT_SUFFIXES:
                yield f


def test_nothing_points_outside_the_repository():
    hits = []
    for f in _scanned_files():
        try:
            text = f.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for needle in _FORBIDDEN:
            if needle in text:
                hits.append(f"{f.relative_to(ROOT)}: {needle}")
    assert not hits, hits
