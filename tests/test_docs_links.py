"""Every relative link and image in README.md and docs/*.md points at a file that exists,
and every ``#anchor`` into a markdown file names one of its headings (GitHub's slugs)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = sorted([REPO / "README.md", *(REPO / "docs").glob("*.md")])
# [text](target) and ![alt](target); the target ends at whitespace or ")"
LINK_RE = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE_RE = re.compile(r"^(```|~~~)")
CODE_SPAN_RE = re.compile(r"`[^`]*`")


def prose_lines(path: Path, blank_code: bool = True) -> list[tuple[int, str]]:
    """(line number, text) of the lines outside fenced code blocks; ``blank_code``: with
    the code spans emptied (a link inside one is not a link)."""
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE_RE.match(line.lstrip()):
            fenced = not fenced
            continue
        if not fenced:
            out.append((n, CODE_SPAN_RE.sub("``", line) if blank_code else line))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of every heading of ``path`` (repeated headings get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out: set[str] = set()
    for _, line in prose_lines(path, blank_code=False):
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        k = seen.get(base, 0)
        seen[base] = k + 1
        out.add(base if k == 0 else f"{base}-{k}")
    return out


def test_the_docs_are_found() -> None:
    names = {p.name for p in DOCS}
    assert {"README.md", "benchmarks.md", "history.md", "development.md"} <= names


def test_slug_matches_github() -> None:
    assert slug("Adaptive with retries (session 7): SR 0.40 → 0.65") == \
        "adaptive-with-retries-session-7-sr-040--065"
    assert slug("Demos per hour (`benchmarks/demos_per_hour.py`)") == \
        "demos-per-hour-benchmarksdemos_per_hourpy"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(doc: Path) -> None:
    problems = []
    for n, line in prose_lines(doc):
        for target in LINK_RE.findall(line):
            if re.match(r"[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            file_part, _, anchor = target.partition("#")
            dest = (doc.parent / file_part).resolve() if file_part else doc
            where = f"{doc.relative_to(REPO)}:{n}: {target}"
            if not dest.exists():
                problems.append(f"{where}: {file_part} does not exist")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{where}: no heading #{anchor} in {dest.relative_to(REPO)}")
    assert not problems, "\n".join(problems)
