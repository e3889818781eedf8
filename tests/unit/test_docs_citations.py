"""Code and docs cite sections of docs/contracts.md, a file in the repository, and each cited
section exists (the design file the contracts came from is not in the repository)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("shared", "gateway", "services", "docs", "tests", "bench", "scripts", "deploy")
SUFFIXES = {".py", ".md", ".yml", ".yaml", ".toml", ".txt", ".json"}
CITATION = re.compile(r"contracts\.md#([a-z0-9-]+)((?:, #[a-z0-9-]+)*)")
DESIGN = re.compile(r"DESIGN(?:\.md| §)")


def _files() -> list[Path]:
    out = [ROOT / "README.md", ROOT / "docker-compose.yml", ROOT / "Makefile"]
    for top in SOURCES:
        out += [p for p in (ROOT / top).rglob("*") if p.suffix in SUFFIXES and "static" not in p.parts]
    return [p for p in out if p.is_file() and p != Path(__file__).resolve()]


def anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces as hyphens."""
    heads = re.findall(r"^#{1,6} (.+?)\s*$", markdown, flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.lower()).replace(" ", "-") for h in heads}


def test_anchors_follow_github() -> None:
    assert anchors("## Capture routes (issue 18)\n### `favor.scene/v1` frame\n") == {
        "capture-routes-issue-18",
        "favorscenev1-frame",
    }


def test_nothing_cites_the_design_file() -> None:
    cited = []
    for p in _files():
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if DESIGN.search(line):
                cited.append(f"{p.relative_to(ROOT)}:{n}")
    assert not cited, "cite docs/contracts.md#<section> instead: " + ", ".join(cited)


def test_every_cited_section_exists() -> None:
    known = anchors((ROOT / "docs" / "contracts.md").read_text())
    missing = []
    for p in _files():
        for m in CITATION.finditer(p.read_text(errors="replace")):
            names = [m.group(1), *re.findall(r"#([a-z0-9-]+)", m.group(2))]
            missing += [f"{p.relative_to(ROOT)}: #{a}" for a in names if a not in known]
    assert not missing, missing
    assert {"scene", "relations", "http-api", "command-line", "motion", "services", "dataset-sequence"} <= known
