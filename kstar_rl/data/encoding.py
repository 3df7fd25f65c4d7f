"""Chunking, compression and chunk naming of the store's arrays, chosen by measurement
(docs/data.md, `python bench/zarr_layout.py`).

Images (uint8, two or more dimensions per frame) are chunked one frame per chunk, so that a
random frame is one small read (8-frame chunks are 2.9x smaller but 40% slower to read at
random). The cameras' other frames (float depth maps, point clouds: the keys under ``depth/``
and ``points/``) are chunked in blocks of about ``MAP_CHUNK_BYTES``: a lazy read decodes the
whole chunk for the one frame it wants (4-frame 64 px depth blocks read 64 random frames in
3.3 ms, 16-frame ones in 5.6 ms with the same codec). Everything else is chunked along time in
blocks of about ``LOW_DIM_CHUNK_BYTES`` (4096-row chunks read 64 random rows cold in 1.9 ms,
256-row ones in 11 ms, 16384-row ones in 3.4 ms, at the same size).

Compression: Blosc zstd level 3 for low-dimensional keys (15% smaller than lz4, and their
chunks are few and stay cached); Blosc lz4hc level 5 for the cameras' frames, read cold 1.9x
(RGB) to 3.3x (depth, with the smaller blocks) faster than zstd for 25-45% more bytes: with a
frame per chunk, decoding was most of a lazy image read. Byte shuffle for numbers, none for
images (bit shuffle makes renders 37-54% larger). Each chunk ends with a CRC-32C of its
compressed bytes, so a damaged chunk fails to decode with a checksum error instead of being
read as other numbers.

Chunk files are named ``c.<i>.<j>...`` in the array's folder (`CHUNK_KEY_ENCODING`), not
Zarr's default ``c/<i>/<j>/...``, which makes a folder per coordinate: three 4 KiB folders for
every one-frame image chunk of 1-2 KiB (a 100-demonstration two-camera store: 2.80 GiB on
disk, 1.29 GiB named flat). Stores written before keep their naming (it is in each array's
metadata) and read as before.
"""

from __future__ import annotations

import numpy as np
from zarr.codecs import BloscCodec, Crc32cCodec

from kstar_rl.keys import IMAGE_MODALITIES

LOW_DIM_CHUNK_BYTES = 256 << 10  # bench/zarr_layout.py
MAP_CHUNK_BYTES = 64 << 10
MAX_LOW_DIM_CHUNK_ROWS = 1 << 14
COMPRESSION_LEVEL = 3
FRAME_COMPRESSION_LEVEL = 5
CHUNK_KEY_ENCODING = {"name": "default", "separator": "."}


def is_image(dtype: np.dtype, frame_shape: tuple[int, ...]) -> bool:
    """Per-frame uint8 arrays of rank >= 2 (H x W [x C]) are images."""
    return np.dtype(dtype) == np.uint8 and len(frame_shape) >= 2


def is_camera_frame(path: str) -> bool:
    """Keys under ``rgb/``, ``depth/`` or ``points/``: one camera's frame per row."""
    return path.split("/", 1)[0] in IMAGE_MODALITIES


def chunk_rows(path: str, dtype: np.dtype, frame_shape: tuple[int, ...]) -> int:
    """Frames per chunk along time of the array at ``path`` (e.g. ``depth/front``)."""
    if is_image(dtype, frame_shape):
        return 1
    row_bytes = max(1, int(np.prod(frame_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    budget = MAP_CHUNK_BYTES if is_camera_frame(path) else LOW_DIM_CHUNK_BYTES
    return int(np.clip(budget // row_bytes, 1, MAX_LOW_DIM_CHUNK_ROWS))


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
