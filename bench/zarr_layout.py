"""The measurements behind the store's chunking and compression (kstar_rl/data/encoding.py).

    python bench/zarr_layout.py [--episodes 6]

On real lift_ball demonstrations (low-dim keys and 64 px renders of the front camera): size on
disk, write time, and the time to read 64 random frames cold (nothing cached), for several
chunk lengths and Blosc compressors.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=6)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = os.path.join(tmp, "demos.zarr")
        collect(
            store,
            CollectionConfig(
                "lift_ball", args.episodes, workers=2, cameras=("front",), image_size=64
            ),
        )
        frames = ZarrStorage(store, cache=True).get(slice(None))
        low_dim = np.concatenate(
            [
                frames[k].reshape(len(frames), -1).numpy()
                for k in ("joint_pos", "joint_vel", "tcp_pose", "gripper", "object_state")
            ],
            axis=1,
        )
        image = frames["rgb", "front"].numpy()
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
                for shuffle in ("shuffle", "bitshuffle") if codec else ("-",):
                    size, write, read = measure(root, f"a{k}", image, chunk, codec, shuffle)
                    k += 1
                    print(
                        f"| 64 px RGB | {chunk} | {name} {shuffle} | {size:.2f} | {write:.2f} "
                        f"| {read:.2f} |"
                    )


if __name__ == "__main__":
    main()
