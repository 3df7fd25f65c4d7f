"""Chunking and compression of the store's arrays, chosen by measurement (docs/data.md).

Images (uint8, three or more dimensions per frame) are chunked one frame per chunk, so that a
random frame is one small read; everything else is chunked along time in blocks of
``LOW_DIM_CHUNK_BYTES`` so that a whole low-dimensional key is a few reads. All arrays use Blosc
with zstd; byte shuffle for numbers, bit shuffle for images.
"""

from __future__ import annotations

import numpy as np
from zarr.codecs import BloscCodec

LOW_DIM_CHUNK_BYTES = 1 << 20  # 1 MiB of rows per chunk (bench/zarr_layout.py)
MAX_LOW_DIM_CHUNK_ROWS = 1 << 16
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


def compressor(dtype: np.dtype, frame_shape: tuple[int, ...]) -> BloscCodec:
    shuffle = "bitshuffle" if is_image(dtype, frame_shape) else "shuffle"
    return BloscCodec(
        cname="zstd",
        clevel=COMPRESSION_LEVEL,
        shuffle=shuffle,
        typesize=np.dtype(dtype).itemsize,
    )
