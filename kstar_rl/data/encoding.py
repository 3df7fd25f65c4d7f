"""Chunking and compression of the store's arrays, chosen by measurement (docs/data.md).

Images (uint8, two or more dimensions per frame) are chunked one frame per chunk, so that a
random frame is one small read (8-frame chunks are 2.9x smaller but 40% slower to read at
random); everything else is chunked along time in blocks of about ``LOW_DIM_CHUNK_BYTES``
(4096-row chunks read 64 random rows cold in 1.9 ms, 256-row ones in 11 ms, 16384-row ones in
3.4 ms, at the same size). All arrays use Blosc zstd level 3 (15% smaller than lz4 at the same
read speed); byte shuffle for numbers, none for images (bit shuffle makes renders 37% larger).
Each chunk ends with a CRC-32C of its compressed bytes, so a damaged chunk fails to decode with
a checksum error instead of being read as other numbers.
"""

from __future__ import annotations

import numpy as np
from zarr.codecs import BloscCodec, Crc32cCodec

LOW_DIM_CHUNK_BYTES = 256 << 10  # bench/zarr_layout.py
MAX_LOW_DIM_CHUNK_ROWS = 1 << 14
COMPRESSION_LEVEL = 3


def is_image(dtype: np.dtype, frame_shape: tuple[int, ...]) -> bool:
    """Per-frame uint8 arrays of rank >= 2 (H x W [x C]) are images."""
    return np.dtype(dtype) == np.uint8 and len(frame_shape) >= 2


def chunk_rows(dtype: np.dtype, frame_shape: tuple[int, ...]) -> int:
    """Frames per chunk along time."""
    if is_image(dtype, frame_shape):
        return 1
    row_bytes = max(1, int(np.prod(frame_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return int(np.clip(LOW_DIM_CHUNK_BYTES // row_bytes, 1, MAX_LOW_DIM_CHUNK_ROWS))


def compressors(dtype: np.dtype, frame_shape: tuple[int, ...]) -> list:
    """The bytes-to-bytes codecs of an array: Blosc, then the chunk's checksum."""
    shuffle = "noshuffle" if is_image(dtype, frame_shape) else "shuffle"
    blosc = BloscCodec(
        cname="zstd",
        clevel=COMPRESSION_LEVEL,
        shuffle=shuffle,
        typesize=np.dtype(dtype).itemsize,
    )
    return [blosc, Crc32cCodec()]
