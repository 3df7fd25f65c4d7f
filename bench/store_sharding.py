"""Sharded camera stores against the layout before: files, size on disk, opening, sampling.

    python bench/store_sharding.py [--episodes 20] [--store PATH] [--image-chunks 1 4 8]

The same frames written through `ZarrStorage.append_episode` as stores were written before
(a file per RGB frame and per 4-frame float32 depth block) and as they are written now
(kstar_rl/data/encoding.py: sharded, 8 RGB frames a chunk, float16 depth), then, for each:
the number of files, the bytes on disk
(`du`), opening with ``cache=True`` (everything decoded into memory; page cache warm after a
first open) and lazy reads of 32 random 5-frame camera windows (the image training's pattern).
``--store`` names the demonstrations to copy; where no store is there (or none is named),
``--episodes`` lift_ball demonstrations are recorded into it first at 64 px (image_cpu's two
RGB-D cameras). ``--image-chunks``: the sharded layout with that many RGB frames per chunk.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import tempfile
import time
from unittest import mock

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch

from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.modules import KStarConfig


def files_and_bytes(path: str) -> tuple[int, int]:
    files = sum(len(names) for _, _, names in os.walk(path))
    used = int(
        subprocess.run(["du", "-sb", path], capture_output=True, text=True).stdout.split()[0]
    )
    blocks = int(
        subprocess.run(["du", "-sk", path], capture_output=True, text=True).stdout.split()[0]
    )
    return files, max(used, blocks * 1024)


def layout_before():
    """Stores as written before sharding: a file per chunk, float32 depth."""
    stack = contextlib.ExitStack()
    stack.enter_context(mock.patch("kstar_rl.data.zarr_storage.shard_rows", return_value=None))
    stack.enter_context(mock.patch("kstar_rl.data.zarr_storage.stored_dtype", lambda p, d: d))
    return stack


def copy_store(source: ZarrStorage, target: str, before: bool, image_chunk: int) -> float:
    """Episode by episode, as collection writes; returns the seconds it took."""
    started = time.perf_counter()
    chunk = mock.patch("kstar_rl.data.encoding.IMAGE_CHUNK_FRAMES", image_chunk)
    with layout_before() if before else contextlib.nullcontext(), chunk:
        out = ZarrStorage(target, mode="w", attributes=source.attributes)
        for episode in range(source.n_episodes):
            start, stop = source.episode_bounds(episode)
            frames = source.get(torch.arange(start, stop))
            out.append_episode(
                frames,
                keyframes=source.keyframes(episode) - start,
                seed=int(source.episode_seeds[episode]),
            )
    return time.perf_counter() - started


def lazy_ms(path: str, batches: int) -> float:
    storage = ZarrStorage(path)
    rng = np.random.default_rng(0)
    cameras = [k for k in storage.keys if isinstance(k, tuple)]
    starts = rng.integers(0, len(storage) - 5, size=(batches, 32))
    storage.get(torch.as_tensor(starts[0]))  # imports and first opens
    begun = time.perf_counter()
    for batch in starts:
        rows = torch.as_tensor((batch[:, None] + np.arange(5)).reshape(-1))
        frames = storage.get(rows)
        for key in cameras:
            frames.get(key)
    return 1000 * (time.perf_counter() - begun) / batches


def open_cached_s(path: str) -> float:
    ZarrStorage(path, cache=True)  # the page cache warm
    begun = time.perf_counter()
    ZarrStorage(path, cache=True)
    return time.perf_counter() - begun


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--store", help="an existing image store to copy the frames from")
    parser.add_argument("--batches", type=int, default=100)
    parser.add_argument("--image-chunks", type=int, nargs="+", default=[8])
    args = parser.parse_args()
    tmp = tempfile.mkdtemp(prefix="store-sharding-")
    try:
        source_path = args.store or os.path.join(tmp, "recorded.zarr")
        if not os.path.exists(source_path):
            observation = KStarConfig.image_cpu().observation
            collect(
                source_path, CollectionConfig.for_policy("lift_ball", args.episodes, observation)
            )
        source = ZarrStorage(source_path)
        print(f"{source.n_episodes} demonstrations, {len(source)} frames, keys {source.keys}")
        print("| layout | files | on disk MiB | write s | open cached s | lazy ms / batch |")
        print("|---|---|---|---|---|---|")
        layouts = [("before: a file per chunk, float32 depth", True, 1)] + [
            (f"sharded, {n} RGB frame{'s' * (n > 1)} a chunk, float16 depth", False, n)
            for n in args.image_chunks
        ]
        for number, (name, before, image_chunk) in enumerate(layouts):
            path = os.path.join(tmp, f"layout-{number}.zarr")
            written = copy_store(source, path, before, image_chunk)
            files, size = files_and_bytes(path)
            opened = open_cached_s(path)
            lazy = lazy_ms(path, args.batches)
            print(
                f"| {name} | {files:,} | {size / 2**20:.1f} | {written:.1f} | {opened:.2f} "
                f"| {lazy:.2f} |"
            )
            shutil.rmtree(path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
