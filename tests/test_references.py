"""Files that the docs, docstrings and comments name exist (stale references mislead)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ["README.md", "docs", "kstar_rl", "recipes", "bench"]
NAMED = re.compile(r"\b((?:tests|bench|recipes|docs)/[\w/.-]+\.(?:py|md|yaml|png))")


def named_paths() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for source in SOURCES:
        path = ROOT / source
        files = [path] if path.is_file() else [*path.rglob("*.py"), *path.rglob("*.md")]
        for file in files:
            for name in NAMED.findall(file.read_text()):
                found.setdefault(name, set()).add(str(file.relative_to(ROOT)))
    return found


def test_every_named_repository_file_exists():
    missing = {
        name: sorted(where)
        for name, where in named_paths().items()
        if not (ROOT / name).exists() and not (ROOT / "docs" / name).exists()
    }
    assert not missing, f"named but not in the repository: {missing}"
