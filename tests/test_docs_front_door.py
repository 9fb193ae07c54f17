"""The docs stay a front door: a short README, short pages, and no change history in them.

Words are counted as `wc -w` counts them (runs of non-whitespace). History (issue numbers,
"before issue N") belongs in CHANGELOG.md, not in the user docs.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
README_MAX_WORDS = 1500
PAGE_MAX_WORDS = 3000
HISTORY = re.compile(r"issue [0-9]+|before issue", re.IGNORECASE)


def words(path: Path) -> int:
    return len(path.read_text(encoding="utf-8").split())


def history_lines(path: Path) -> list[str]:
    return [f"{path.name}:{n}: {line.strip()}"
            for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if HISTORY.search(line)]


def test_history_pattern_matches_what_it_must():
    assert HISTORY.search("measured before Issue 10's batching")
    assert HISTORY.search("(issue 4)")
    assert not HISTORY.search("an issue with the link")


def test_readme_is_short():
    assert words(README) <= README_MAX_WORDS


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.name)
def test_docs_page_is_short(page):
    assert words(page) <= PAGE_MAX_WORDS


@pytest.mark.parametrize("page", [README, *DOCS], ids=lambda p: p.name)
def test_no_change_history_in_user_docs(page):
    assert history_lines(page) == []


def test_no_change_history_in_product_code():
    code = sorted(p for d in ("companion", "sim", "benchmarks", "tools") for p in (ROOT / d).rglob("*.py"))
    assert code and [line for p in code for line in history_lines(p)] == []
