"""``python -m kstar_rl.data.verify STORE [STORE ...]``: check demonstration stores whole.

Opens each store (which checks its metadata and, for stores written with every chunk stored,
that no chunk of a committed episode is missing), then decodes every chunk (checksums and
compression). Prints one line per store and each problem found; exits 1 if any store is damaged
or cannot be opened, 0 otherwise.
"""

from __future__ import annotations

import argparse
import sys

from kstar_rl.data.layout import StoreError
from kstar_rl.data.zarr_storage import ZarrStorage


def verify_store(path: str) -> tuple[ZarrStorage | None, list[str]]:
    """The store at ``path`` (None if it cannot be opened) and its problems (empty: whole)."""
    try:
        storage = ZarrStorage(path)
    except StoreError as error:
        return None, [str(error)]
    return storage, storage.verify()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kstar_rl.data.verify", description=__doc__)
    parser.add_argument("stores", nargs="+", help="store paths or URLs")
    damaged = 0
    for path in parser.parse_args(argv).stores:
        storage, problems = verify_store(path)
        damaged += bool(problems)
        if problems:
            print(f"DAMAGED {path}: {len(problems)} problem{'s' * (len(problems) != 1)}")
            for problem in problems:
                print(f"  {problem}")
        else:
            print(f"ok {path}: {storage.n_episodes} episodes, {len(storage)} frames")
    return 1 if damaged else 0


if __name__ == "__main__":
    sys.exit(main())
