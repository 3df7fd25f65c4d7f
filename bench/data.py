"""Demonstration-store speed, size and memory (the tables of docs/data.md and performance.md).

    python bench/data.py [--episodes 20] [--batches 200] [--big-frames 20000]
    python bench/data.py --store data/demos_image_cpu/lift_ball_100_image_cpu.zarr [--batches 60]

1. Window sampling: keyframe windows (history 2, chunk 2, batch 64) from the same lift_ball
   demonstrations in ZarrStorage (cached and lazy) and in TorchRL's LazyMemmapStorage, side by
   side, with the same rows; low-dim only and with two 64x64 cameras.
2. Disk size of the store against the raw bytes, per key.
3. Memory: peak RSS of a fresh process sampling lazily from a store of random images several
   times larger than the process's budget, against the cached mode's footprint.

With ``--store``: an existing image store as the image_cpu training loop reads it, the time to
open it cached and the loop's replay sampling, cached against lazy.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
import zarr
from torchrl.data import LazyMemmapStorage

from kstar_rl.data import KeyframeWindow, KeyframeWindowSampler, ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect

BATCH = 64
logging.getLogger("torchrl").setLevel(logging.WARNING)


def sample_time(get, rows: torch.Tensor, transform, batches: int) -> float:
    """Mean ms per batch of windows: read the rows, shape the sample."""
    generator = torch.Generator().manual_seed(0)
    picks = [torch.randint(len(rows), (BATCH,), generator=generator) for _ in range(batches)]
    transform(get(rows[picks[0]]))  # warm-up
    start = time.perf_counter()
    for pick in picks:
        transform(get(rows[pick]))
    return (time.perf_counter() - start) / batches * 1e3


def window_table(store: str, batches: int, tmp: Path, label: str) -> list[str]:
    cached = ZarrStorage(store, cache=True)
    lazy = ZarrStorage(store)
    rows, _, _ = KeyframeWindowSampler(2, 2).windows(cached)
    memmap = LazyMemmapStorage(len(cached), scratch_dir=str(tmp / f"memmap-{label}"))
    memmap.set(torch.arange(len(cached)), cached.get(slice(None)))
    transform = KeyframeWindow(2, 2)
    timings: dict[str, list[float]] = {}
    storages = (
        ("ZarrStorage cache=True", cached.get),
        ("LazyMemmapStorage", memmap.get),
        ("ZarrStorage lazy", lazy.get),
    )
    for _ in range(3):  # interleaved repeats, best of three
        for name, get in storages:
            timings.setdefault(name, []).append(sample_time(get, rows, transform, batches))
    lines = []
    for name, values in timings.items():
        ms = min(values)
        lines.append(f"| {label} | {name} | {ms:.2f} | {BATCH / ms * 1e3:,.0f} |")
    return lines


def size_table(store: str) -> list[str]:
    root = zarr.open_group(store, mode="r")
    lines = []
    total_raw = total_disk = 0
    for path, array in ZarrStorage(store)._arrays.items():
        raw = array.nbytes
        disk = root[f"data/{path}"].nbytes_stored()
        total_raw += raw
        total_disk += disk
        lines.append(
            f"| {path} | {array.chunks[0]} | {raw / 2**20:.2f} | {disk / 2**20:.2f} | "
            f"{raw / max(disk, 1):.1f}x |"
        )
    lines.append(
        f"| **all data** | | {total_raw / 2**20:.2f} | {total_disk / 2**20:.2f} | "
        f"{total_raw / max(total_disk, 1):.1f}x |"
    )
    return lines


def write_big_store(path: str, frames: int, size: int) -> None:
    storage = ZarrStorage(
        path, mode="w", attributes={"robot": "panda", "task": "synthetic", "control_rate": 50}
    )
    rng = np.random.default_rng(0)
    per_episode = 500
    for start in range(0, frames, per_episode):
        n = min(per_episode, frames - start)
        storage.append_episode(
            {
                "joint_pos": rng.normal(size=(n, 14)).astype(np.float32),
                "rgb": {"front": rng.integers(0, 255, (n, size, size, 3), dtype=np.uint8)},
            },
            keyframes=np.arange(49, n, 50),
        )


def peak_rss_sampling(path: str, cache: bool, batches: int) -> tuple[float, float, float]:
    """RSS (MiB) of a fresh process: after imports, after opening, peak while sampling."""
    code = f"""
import torch
from kstar_rl.data import ZarrStorage
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
imported = rss()
s = ZarrStorage({path!r}, cache={cache})
opened = peak = rss()
g = torch.Generator().manual_seed(0)
for _ in range({batches}):
    s.get(torch.randint(len(s), (64,), generator=g))
    peak = max(peak, rss())
print(imported, opened, peak)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    imported, opened, peak = map(float, out.stdout.split())
    return imported, opened, peak


def disk_use(path: str) -> tuple[float, int, int]:
    """(GiB of disk blocks, files, folders) under ``path``: folders count, as ``du`` counts them."""
    blocks, files, folders = 0, 0, 0
    for folder, _, names in os.walk(path):
        folders += 1
        blocks += os.stat(folder).st_blocks
        for name in names:
            files += 1
            blocks += os.stat(os.path.join(folder, name)).st_blocks
    return blocks * 512 / 2**30, files, folders


def store_table(path: str, batches: int) -> None:
    """An existing store as the image_cpu training loop reads it: the time to open it cached
    (everything decoded into memory) and its replay sampling, cached and lazy, median ms per
    batch of the loop's own buffer (`build_run`), timed round-robin."""
    from kstar_rl.training import TrainSettings
    from kstar_rl.training.loop import build_run

    start = time.perf_counter()
    storage = ZarrStorage(path, cache=True)
    print(f"\n## {path}: opened cached in {time.perf_counter() - start:.1f} s")
    gib, files, folders = disk_use(path)
    print(f"on disk: {gib:.2f} GiB, {files} files, {folders} folders")
    # the policy observes the cameras as the store recorded them (a zoom, if any)
    zoom = storage.attributes.get("camera_zoom")
    model = {"vision": {"zoom": zoom}} if zoom else {}
    del storage
    with tempfile.TemporaryDirectory() as tmp:
        buffers = {}
        for cache in (True, False):
            settings = TrainSettings(
                store=path, out_dir=f"{tmp}/{cache}", preset="image_cpu", steps=10**6,
                device="cpu", progress=False, cache=cache, validation_episodes=0, model=model,
            )  # fmt: skip
            buffers[cache] = build_run(settings).buffer
        times: dict[bool, list[float]] = {True: [], False: []}
        for round_ in range(batches + 5):
            for cache, buffer in buffers.items():
                start = time.perf_counter()
                buffer.sample()
                if round_ >= 5:  # after a warm-up
                    times[cache].append((time.perf_counter() - start) * 1e3)
    cached, lazy = (statistics.median(times[c]) for c in (True, False))
    print("| image_cpu training sampling | ms / batch |\n|---|---|")
    print(f"| cached | {cached:.2f} |\n| lazy | {lazy:.2f} |")
    print(f"\nlazy / cached: {lazy / cached:.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--batches", type=int, default=200)
    parser.add_argument("--big-frames", type=int, default=20000)
    parser.add_argument("--big-size", type=int, default=128)
    parser.add_argument(
        "--store", help="only time this existing store as image training reads it (open, sample)"
    )
    args = parser.parse_args()
    print(f"torch {torch.__version__}, zarr {zarr.__version__}, {os.cpu_count()} CPUs\n")
    if args.store:
        store_table(args.store, args.batches)
        return

    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        low_dim = str(tmp / "lift_ball.zarr")
        images = str(tmp / "lift_ball_rgb.zarr")
        start = time.perf_counter()
        collect(low_dim, CollectionConfig("lift_ball", args.episodes, workers=2))
        low_dim_s = time.perf_counter() - start
        start = time.perf_counter()
        collect(
            images,
            CollectionConfig(
                "lift_ball", args.episodes, workers=2, cameras=("front", "overhead"), image_size=64
            ),
        )
        images_s = time.perf_counter() - start
        frames = len(ZarrStorage(low_dim))
        print(
            f"collected {args.episodes} lift_ball demos ({frames} frames): low-dim "
            f"{low_dim_s:.1f} s, with 2 x 64 px cameras {images_s:.1f} s (2 workers)\n"
        )

        print(f"## Keyframe windows (history 2, chunk 2, batch {BATCH}), mean of {args.batches}")
        print("| data | storage | ms / batch | samples / s |\n|---|---|---|---|")
        for line in window_table(low_dim, args.batches, tmp, "low-dim"):
            print(line)
        for line in window_table(images, args.batches, tmp, "2 x 64 px RGB"):
            print(line)

        print("\n## Disk size (Blosc zstd 3), the store with cameras")
        print("| key | chunk rows | raw MiB | on disk MiB | ratio |\n|---|---|---|---|---|")
        for line in size_table(images):
            print(line)

        big = str(tmp / "big.zarr")
        start = time.perf_counter()
        write_big_store(big, args.big_frames, args.big_size)
        write_s = time.perf_counter() - start
        raw = args.big_frames * args.big_size**2 * 3 / 2**20
        print(
            f"\n## Memory: random {args.big_size} px images, {args.big_frames} frames "
            f"({raw:.0f} MiB raw, written in {write_s:.1f} s), {args.batches} batches of 64"
        )
        print("| mode | RSS after imports MiB | after open | peak while sampling |")
        print("|---|---|---|---|")
        for cache in (False, True):
            imported, opened, peak = peak_rss_sampling(big, cache, args.batches)
            mode = "cache=True" if cache else "lazy"
            print(f"| {mode} | {imported:.0f} | {opened:.0f} | {peak:.0f} |")
        lazy = ZarrStorage(big)
        rows = torch.arange(len(lazy))
        ms = sample_time(lazy.get, rows.unsqueeze(1), lambda td: td, args.batches)
        print(f"\nlazy random reads of 64 frames from it: {ms:.1f} ms / batch")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nthis process's peak RSS: {peak:.0f} MiB")


if __name__ == "__main__":
    main()
