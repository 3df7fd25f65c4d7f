"""Which code produced a result: the git commit of the library's checkout.

Results (reproduce's cells) and demonstration stores record it, so a number can be traced to
the code that trained it and a store collected by other code is not reused by name unseen.
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

UNKNOWN = "unknown"  # not a git checkout (an installed wheel), or git is absent


@functools.cache
def code_commit() -> str:
    """The commit of the checkout the library runs from, ``<sha>-dirty`` when tracked files
    differ from it, `UNKNOWN` outside a checkout."""
    root = Path(__file__).resolve().parents[1]

    def git(*arguments: str) -> str | None:
        try:
            done = subprocess.run(
                ["git", "-C", str(root), *arguments], capture_output=True, text=True, timeout=30
            )
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if not commit:
        return UNKNOWN
    changed = git("status", "--porcelain", "--untracked-files=no")
    return f"{commit}-dirty" if changed else commit
