"""Chunking, compression and chunk naming of the store's arrays, chosen by measurement
(docs/data.md, `python bench/zarr_layout.py`).

Images (uint8, two or more dimensions per frame) are chunked 8 frames per chunk inside their
shards: 2.7x smaller than a frame per chunk and, through the lazy reader's chunk cache, no
slower to sample in training's pattern (bench/store_sharding.py; a frame per chunk was the
choice while every chunk was a file of its own). The cameras' other frames (float depth
maps, point clouds: the keys under ``depth/`` and ``points/``) are chunked in blocks of about
``MAP_CHUNK_BYTES`` decoded: a lazy read decodes the whole chunk for the one frame it wants
(4-frame 64 px float32 depth blocks read 64 random frames in 3.3 ms, 16-frame ones in 5.6 ms
with the same codec). Everything else is chunked along time in
blocks of about ``LOW_DIM_CHUNK_BYTES`` (4096-row chunks read 64 random rows cold in 1.9 ms,
256-row ones in 11 ms, 16384-row ones in 3.4 ms, at the same size).

Compression: Blosc zstd level 3 for low-dimensional keys (15% smaller than lz4, and their
chunks are few and stay cached); Blosc lz4hc level 5 for the cameras' frames, read cold 1.9x
(RGB) to 3.3x (depth, with the smaller blocks) faster than zstd for 25-45% more bytes: with a
frame per chunk, decoding was most of a lazy image read. Byte shuffle for numbers, none for
images (bit shuffle makes renders 37-54% larger). Each chunk ends with a CRC-32C of its
compressed bytes, so a damaged chunk fails to decode with a checksum error instead of being
read as other numbers.

The cameras' arrays are sharded (Zarr v3's sharding codec): their chunks, one frame or a
small depth block each, live inside shard files of about ``SHARD_BYTES`` of raw frames, each
with an index of its chunks' offsets at its end. A 64 px two-camera store of 100
demonstrations was 137,753 chunk files; sharded it is about one file per shard (docs/
performance.md, "Sharded image stores"). A shard is rewritten whole, atomically, when an
episode is appended into it; reading a frame reads only its chunk's bytes.

Depth maps are stored as float16 metres (`stored_dtype`) and read back as the float32 they
were given: 2.6x smaller compressed than float32, and the rounding (relative 2^-11: at most
0.6 mm within 3 m of the camera, measured on lift_ball's renders) is below what a 64 px depth
pixel resolves. The store records both dtypes; stores written before hold float32 and read as
before.

Chunk files are named ``c.<i>.<j>...`` in the array's folder (`CHUNK_KEY_ENCODING`), not
Zarr's default ``c/<i>/<j>/...``, which makes a folder per coordinate: three 4 KiB folders for
every one-frame image chunk of 1-2 KiB (a 100-demonstration two-camera store: 2.80 GiB on
disk, 1.29 GiB named flat). Stores written before keep their naming (it is in each array's
metadata) and read as before.
"""

from __future__ import annotations

import numpy as np
from zarr.codecs import BloscCodec, Crc32cCodec

from kstar_rl.keys import DEPTH, IMAGE_MODALITIES

LOW_DIM_CHUNK_BYTES = 256 << 10  # bench/zarr_layout.py
MAP_CHUNK_BYTES = 64 << 10
MAX_LOW_DIM_CHUNK_ROWS = 1 << 14
COMPRESSION_LEVEL = 3
FRAME_COMPRESSION_LEVEL = 5
CHUNK_KEY_ENCODING = {"name": "default", "separator": "."}
IMAGE_CHUNK_FRAMES = 8  # bench/store_sharding.py --image-chunks
SHARD_BYTES = 8 << 20  # raw frames per camera shard file (bench/zarr_layout.py --shards)


def stored_dtype(path: str, dtype: np.dtype) -> np.dtype:
    """The dtype the array at ``path`` is stored in: float16 for depth maps, else its own."""
    dtype = np.dtype(dtype)
    if path.split("/", 1)[0] == DEPTH and dtype.kind == "f" and dtype.itemsize > 2:
        return np.dtype(np.float16)
    return dtype


def is_image(dtype: np.dtype, frame_shape: tuple[int, ...]) -> bool:
    """Per-frame uint8 arrays of rank >= 2 (H x W [x C]) are images."""
    return np.dtype(dtype) == np.uint8 and len(frame_shape) >= 2


def is_camera_frame(path: str) -> bool:
    """Keys under ``rgb/``, ``depth/`` or ``points/``: one camera's frame per row."""
    return path.split("/", 1)[0] in IMAGE_MODALITIES


def chunk_rows(path: str, dtype: np.dtype, frame_shape: tuple[int, ...]) -> int:
    """Frames per chunk along time of the array at ``path`` (e.g. ``depth/front``)."""
    if is_image(dtype, frame_shape):
        return IMAGE_CHUNK_FRAMES
    row_bytes = max(1, int(np.prod(frame_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    budget = MAP_CHUNK_BYTES if is_camera_frame(path) else LOW_DIM_CHUNK_BYTES
    return int(np.clip(budget // row_bytes, 1, MAX_LOW_DIM_CHUNK_ROWS))


def shard_rows(path: str, dtype: np.dtype, frame_shape: tuple[int, ...]) -> int | None:
    """Frames per shard file of the array at ``path``, a multiple of its chunk's frames; None
    for the arrays that are not sharded (everything but the cameras' frames)."""
    if not is_camera_frame(path):
        return None
    step = chunk_rows(path, dtype, frame_shape)
    row_bytes = max(1, int(np.prod(frame_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return step * max(1, SHARD_BYTES // (row_bytes * step))


def compressors(path: str, dtype: np.dtype, frame_shape: tuple[int, ...]) -> list:
    """The bytes-to-bytes codecs of the array at ``path``: Blosc, then the chunk's checksum."""
    shuffle = "noshuffle" if is_image(dtype, frame_shape) else "shuffle"
    frames = is_camera_frame(path)
    blosc = BloscCodec(
        cname="lz4hc" if frames else "zstd",
        clevel=FRAME_COMPRESSION_LEVEL if frames else COMPRESSION_LEVEL,
        shuffle=shuffle,
        typesize=np.dtype(dtype).itemsize,
    )
    return [blosc, Crc32cCodec()]
