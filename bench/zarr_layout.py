"""The measurements behind the store's chunking and compression (kstar_rl/data/encoding.py).

    python bench/zarr_layout.py [--episodes 6]
    python bench/zarr_layout.py --store data/demos_image_cpu/<store>.zarr [--frames 4000]

On real demonstrations (low-dim keys, 64 px renders and depth maps of the front camera): size
on disk, write time, and the time to read 64 random frames cold (nothing cached, through the
library's own lazy reader), for several chunk lengths and Blosc compressors. Without
``--store``, ``--episodes`` lift_ball demonstrations are recorded first; with it, the first
``--frames`` frames of that store are used.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from kstar_rl.data import ZarrStorage
from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.collection import CollectionConfig, collect

COMPRESSORS = {
    "none": None,
    "lz4": lambda shuffle: BloscCodec(cname="lz4", clevel=5, shuffle=shuffle),
    "lz4hc-5": lambda shuffle: BloscCodec(cname="lz4hc", clevel=5, shuffle=shuffle),
    "zstd-3": lambda shuffle: BloscCodec(cname="zstd", clevel=3, shuffle=shuffle),
    "zstd-7": lambda shuffle: BloscCodec(cname="zstd", clevel=7, shuffle=shuffle),
}


def measure(root: zarr.Group, name: str, value: np.ndarray, chunk: int, codec, shuffle: str):
    compressors = None if codec is None else codec(shuffle)
    start = time.perf_counter()
    array = root.create_array(
        name,
        shape=value.shape,
        dtype=value.dtype,
        chunks=(chunk, *value.shape[1:]),
        compressors=compressors,
    )
    array[:] = value
    write = time.perf_counter() - start
    rng = np.random.default_rng(0)
    reads = []
    for _ in range(10):
        rows = np.unique(rng.integers(0, len(value), 64))
        start = time.perf_counter()
        ChunkedReader(256 << 20).read(name, array, rows)
        reads.append(time.perf_counter() - start)
    return array.nbytes_stored() / 2**20, write, float(np.median(reads)) * 1e3


def demonstration_frames(args, tmp: str):
    """The frames the layouts are measured on: a store's first ``--frames``, or freshly
    recorded lift_ball demonstrations with the front camera's RGB-D."""
    if args.store:
        storage = ZarrStorage(args.store)
        return storage.get(slice(0, min(args.frames, len(storage))))
    store = os.path.join(tmp, "demos.zarr")
    collect(
        store,
        CollectionConfig(
            "lift_ball", args.episodes, workers=2, cameras=("front",), image_size=64, depth=True
        ),
    )
    return ZarrStorage(store, cache=True).get(slice(None))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--store", help="an existing image store to take the frames from")
    parser.add_argument("--frames", type=int, default=4000)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        frames = demonstration_frames(args, tmp)
        low_dim = np.concatenate(
            [
                frames[k].reshape(len(frames), -1).numpy()
                for k in ("joint_pos", "joint_vel", "tcp_pose", "gripper", "object_state")
                if k in frames.keys()
            ],
            axis=1,
        )
        image = frames["rgb", "front"].numpy()
        has_depth = ("depth", "front") in frames.keys(include_nested=True)
        depth = frames["depth", "front"].numpy() if has_depth else None
        print(
            f"{len(frames)} frames; low-dim block {low_dim.shape} float32 "
            f"({low_dim.nbytes / 2**20:.2f} MiB), images {image.shape} uint8 "
            f"({image.nbytes / 2**20:.1f} MiB)\n"
        )
        root = zarr.open_group(os.path.join(tmp, "layout.zarr"), mode="w")
        print(
            "| data | chunk rows | compressor | MiB on disk | write s | cold read of 64 rows ms |"
        )
        print("|---|---|---|---|---|---|")
        k = 0
        for chunk in (256, 4096, 16384):
            for name, codec in COMPRESSORS.items():
                size, write, read = measure(root, f"a{k}", low_dim, chunk, codec, "shuffle")
                k += 1
                print(f"| low-dim | {chunk} | {name} | {size:.3f} | {write:.3f} | {read:.2f} |")
        for chunk in (1, 8):
            for name, codec in COMPRESSORS.items():
                for shuffle in ("noshuffle", "bitshuffle") if codec else ("-",):
                    size, write, read = measure(root, f"a{k}", image, chunk, codec, shuffle)
                    k += 1
                    print(
                        f"| 64 px RGB | {chunk} | {name} {shuffle} | {size:.2f} | {write:.2f} "
                        f"| {read:.2f} |"
                    )
        if depth is None:
            return
        for chunk in (4, 16):  # 64 x 64 float32 depth: chunk_rows gives 4 rows (16 before)
            for name, codec in COMPRESSORS.items():
                size, write, read = measure(root, f"a{k}", depth, chunk, codec, "shuffle")
                k += 1
                print(
                    f"| 64 px depth (float32) | {chunk} | {name} | {size:.2f} | {write:.2f} "
                    f"| {read:.2f} |"
                )


if __name__ == "__main__":
    main()
