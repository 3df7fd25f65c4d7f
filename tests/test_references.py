"""Files that the docs, docstrings and comments name exist (stale references mislead), and
nothing points outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ["README.md", "data/README.md", "docs", "kstar_rl", "recipes", "bench", "tests"]
NAMED = re.compile(r"\b((?:kstar_rl|tests|bench|recipes|docs)/[\w/.-]+\.(?:py|md|yaml|png))")
# a relative markdown link: [text](target) or [text](target#anchor)
LINK = re.compile(r"\]\((?!https?:|mailto:|#)([^)#\s]+)(?:#[^)]*)?\)")
OUTSIDE = re.compile(r"\.\./shared|\.\./\.library|/work/|/root/|/home/\w+")


def source_files() -> list[Path]:
    files: list[Path] = []
    for source in SOURCES:
        path = ROOT / source
        files += [path] if path.is_file() else [*path.rglob("*.py"), *path.rglob("*.md")]
    return [f for f in files if f.resolve() != Path(__file__).resolve()]


def named_paths() -> dict[str, set[str]]:
    found: dict[str, set[str]] = {}
    for file in source_files():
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


def test_every_relative_markdown_link_resolves():
    broken = [
        f"{md.relative_to(ROOT)} -> {target}"
        for md in source_files()
        if md.suffix == ".md"
        for target in LINK.findall(md.read_text())
        if not (md.parent / target).exists()
    ]
    assert not broken, f"links to missing files: {broken}"


def test_nothing_points_outside_the_repository():
    outside = [
        f"{file.relative_to(ROOT)}: {match.group(0)}"
        for file in source_files()
        for match in OUTSIDE.finditer(file.read_text())
    ]
    assert not outside, f"references outside the repository: {outside}"
