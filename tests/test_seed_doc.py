"""docs/seed.md, the seed's rules: every ``docs/seed.md#<anchor>`` the repository cites is a
heading there, and nothing in the repository points at the seed's files outside it.

Pure and fast: reads files, starts no process.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path

from tests.helpers import ROOT

SEED_DOC = ROOT / "docs" / "seed.md"
#: Files whose citations are checked.
CITING_SUFFIXES = (".py", ".txt", ".md")
#: Not the repository's own files: git's, the venv, and what .gitignore keeps out (build
#: output, caches, run folders).
SKIP_DIRS = {".git", ".venv", "runs", "build", "__pycache__", ".pytest_cache", ".mypy_cache",
             ".ruff_cache", ".hypothesis", ".grimp_cache"}
SKIP_SUFFIXES = (".egg-info", ".mcap")
#: Spelled in two pieces so that this file does not name them itself.
FORBIDDEN = ("/work/" + "shared", "path-planning" + "-report")

CITATION = re.compile(r"\bseed\.md#([\w-]+)")
HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$")
FENCE = re.compile(r"^\s*(```|~~~)")


def repo_files() -> Iterator[Path]:
    """Every file of the repository outside the skipped folders (symlinked folders, such as
    the ``mazebot`` package's links to the source folders, are not followed)."""
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = sorted(d for d in dirnames
                             if d not in SKIP_DIRS and not d.endswith(SKIP_SUFFIXES))
        for name in sorted(filenames):
            if not name.endswith(SKIP_SUFFIXES):
                yield Path(dirpath) / name


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: inline markup and punctuation dropped (letters,
    digits, spaces, hyphens and underscores kept), lowercase, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link: its text
    text = text.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(markdown: str) -> set[str]:
    """The heading anchors of a Markdown text (outside code fences), with GitHub's ``-1``,
    ``-2`` ... suffixes for repeated headings."""
    out: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in markdown.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m is None:
            continue
        base = github_anchor(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def test_github_anchor_rules() -> None:
    assert github_anchor("Free-space planner") == "free-space-planner"
    assert github_anchor("What we do differently") == "what-we-do-differently"
    assert github_anchor("Maze, and `coordinates`!") == "maze-and-coordinates"
    assert github_anchor("A [link](x.md) (here)") == "a-link-here"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n### B c #\n") == {"a", "a-1", "b-c"}


def test_seed_doc_has_its_sections() -> None:
    have = anchors(SEED_DOC.read_text(encoding="utf-8"))
    for section in ("maze-and-coordinates", "figures-reproduced", "range-detection",
                    "free-space-planner", "replanning-and-end-conditions", "diagonal-extension",
                    "pid-control", "heading-priority", "gains", "what-we-do-differently"):
        assert section in have, (section, sorted(have))


def test_every_cited_seed_anchor_is_a_heading_of_docs_seed_md() -> None:
    doc = SEED_DOC.read_text(encoding="utf-8")
    have = anchors(doc)
    cited: dict[str, list[str]] = {}
    for path in repo_files():
        if not path.name.endswith(CITING_SUFFIXES):
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            for anchor in CITATION.findall(line):
                cited.setdefault(anchor, []).append(f"{path.relative_to(ROOT)}:{lineno}")
    # The page's own links to its sections.
    for anchor in re.findall(r"\]\(#([\w-]+)\)", doc):
        cited.setdefault(anchor, []).append("docs/seed.md")
    assert cited, "nothing cites docs/seed.md"
    missing = {a: where for a, where in cited.items() if a not in have}
    assert not missing, f"cited anchors not in docs/seed.md {sorted(have)}: {missing}"


def test_nothing_points_outside_the_repository_at_the_seed() -> None:
    found: list[str] = []
    for path in repo_files():
        data = path.read_bytes()
        found += [f"{path.relative_to(ROOT)}: {s}" for s in FORBIDDEN if s.encode() in data]
    assert not found, found
