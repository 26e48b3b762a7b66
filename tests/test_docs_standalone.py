"""The documentation stands alone: every docs page the code and the docs cite exists (with the
cited heading), the published-results page agrees with the shipped data, every declared
dependency is used and explained in docs/architecture.md, and README.md and docs/*.md describe
the product, not its history (no issue numbers, rounds, sessions or who did what)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hoeval.published import load_published

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("hoprep", "hoeval", "hogsdf", "cli", "bench", "tests", "docs")

# ``docs/<page>.md``, optionally with ``#anchor`` or ``#a, #b`` (one page, several headings)
DOC_REF = re.compile(r"docs/([\w-]+)\.md((?:#[a-z0-9-]+)(?:, #[a-z0-9-]+)*)?")
LOCAL_LINK = re.compile(r"\]\(#([a-z0-9-]+)\)")

# distribution name -> import name, where they differ
IMPORT_NAME = {"opencv-python-headless": "cv2", "pyyaml": "yaml", "scikit-image": "skimage",
               "libigl": "igl", "point-cloud-utils": "point_cloud_utils"}
# used without an import statement of its own: distribution -> the code that loads it
LOADED_BY = {"manifold3d": 'engine="manifold"'}


def _text_files():
    files = [ROOT / "README.md"]
    for top in SOURCES:
        files += sorted((ROOT / top).rglob("*.py")) + sorted((ROOT / top).rglob("*.md"))
    return [f for f in files if "__pycache__" not in f.parts]


def _anchors(page: Path) -> set[str]:
    """GitHub-style anchors of the page's headings (code blocks skipped)."""
    anchors, in_code = set(), False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = None if in_code else re.match(r"#{1,6}\s+(.*)", line)
        if m:
            anchors.add(re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-"))
    return anchors


def test_cited_docs_pages_and_headings_exist():
    bad = []
    for path in _text_files():
        text = path.read_text(encoding="utf-8")
        for m in DOC_REF.finditer(text):
            page = ROOT / "docs" / f"{m.group(1)}.md"
            if not page.exists():
                bad.append(f"{path.relative_to(ROOT)}: {m.group(0)} (no such page)")
                continue
            missing = [a for a in re.findall(r"#([a-z0-9-]+)", m.group(2) or "")
                       if a not in _anchors(page)]
            if missing:
                bad.append(f"{path.relative_to(ROOT)}: {m.group(0)} (no heading {missing})")
        if path.suffix == ".md":
            for m in LOCAL_LINK.finditer(text):
                if m.group(1) not in _anchors(path):
                    bad.append(f"{path.relative_to(ROOT)}: #{m.group(1)} (no such heading)")
    assert not bad, "\n".join(bad)


def _page_table(text: str, heading: str) -> dict[str, dict[str, float | None]]:
    """The first Markdown table after ``heading``: method -> {metric: value or None}."""
    table = []
    for line in text.split(heading + "\n", 1)[1].splitlines():
        if line.startswith("|"):
            table.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif table:
            break
    header = [c.strip("`") for c in table[0]]
    return {cells[0]: {h: None if c == "-" else float(c) for h, c in zip(header[1:], cells[1:])}
            for cells in table[2:]}


@pytest.mark.parametrize("dataset, heading", [("obman", "### ObMan"), ("dexycb", "### DexYCB")])
def test_published_results_page_matches_shipped_rows(dataset, heading):
    text = (ROOT / "docs" / "published-results.md").read_text(encoding="utf-8")
    page = _page_table(text, heading)
    shipped = load_published(dataset)
    assert len(page) == len(shipped)
    for row in shipped:
        assert row.method in page, row.method
        assert set(page[row.method]) == set(row.values), row.method
        for metric, value in page[row.method].items():
            expected = row.values[metric]
            if expected is None:
                assert value is None, (row.method, metric)
            else:
                assert value == pytest.approx(expected, abs=1e-9), (row.method, metric)


def _declared() -> list[tuple[str, str]]:
    """(group, distribution name) of every dependency in pyproject.toml."""
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    groups = [("core", project["dependencies"])] + list(project.get("optional-dependencies", {}).items())
    return [(group, re.match(r"[A-Za-z0-9_.-]+", spec).group(0).lower())
            for group, specs in groups for spec in specs]


def test_every_declared_dependency_is_used():
    code = "\n".join(p.read_text(encoding="utf-8") for p in _text_files() if p.suffix == ".py")
    unused = []
    for group, dist in _declared():
        if dist in LOADED_BY:
            used = LOADED_BY[dist] in code
        else:
            name = IMPORT_NAME.get(dist, dist.replace("-", "_"))
            used = re.search(rf"^\s*(?:import|from)\s+{re.escape(name)}\b", code, re.M) is not None
        if not used:
            unused.append(f"{dist} ({group})")
    assert not unused, f"declared but never used: {unused}"


def test_every_declared_dependency_is_explained():
    arch = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    section = arch.split("## Dependencies", 1)[1]
    missing = sorted({dist for _, dist in _declared()
                      if not re.search(rf"(?<![\w-]){re.escape(dist)}(?![\w-])", section, re.I)})
    assert not missing, f"not in docs/architecture.md, Dependencies: {missing}"


def test_every_named_markdown_page_is_in_the_repository():
    # Bare names too ("see architecture.md"): a page the repository does not hold is a dead end.
    have = {p.name for p in ROOT.glob("*.md")} | {p.name for p in _text_files() if p.suffix == ".md"}
    named = re.compile(r"(?<![\w/.-])([\w-]+\.md)\b")
    bad = sorted({f"{path.relative_to(ROOT)}: {m.group(1)}" for path in _text_files()
                  for m in named.finditer(path.read_text(encoding="utf-8"))
                  if m.group(1) not in have})
    assert not bad, "\n".join(bad)


# Words of a lab notebook, not of a product's docs: issue numbers, benchmark "rounds", work
# "sessions", who did what. "round trip" and "round-robin" are technical and allowed.
HISTORY = re.compile(r"\b(?:rounds?\b(?![- ](?:trip|robin))|sessions?\b|the lead\b|engineers?\b"
                     r"|issues? #?\d+|PR #?\d+)|(?<![\w&/])#\d+\b", re.I)


def _product_pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_history_pattern_catches_notebook_wording():
    for text in ("Second round: the tree", "measured in this session", "the lead reran it",
                 "8 engineers", "issue #18", "issue 5", "fixed in #17", "after three rounds"):
        assert HISTORY.search(text), text
    for text in ("a JPEG round trip", "shards are round-robin", "rounded to a superellipse",
                 "float32 rounding", "background grounds", "an issue with the mesh",
                 "docs/geometry.md#method"):
        assert not HISTORY.search(text), text


def test_docs_describe_the_product_not_its_history():
    bad = []
    for page in _product_pages():
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            m = HISTORY.search(line)
            if m:
                bad.append(f"{page.relative_to(ROOT)}:{n}: {m.group(0)!r} in {line.strip()[:100]}")
    assert not bad, "\n".join(bad)
