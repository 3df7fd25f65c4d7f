"""Per-key statistics of a store's numeric arrays, for normalisation (min-max to [-1, 1]).

Computed by streaming over blocks of rows (so a store larger than memory is fine) and stored
in the root attributes as plain lists, tagged with the number of frames they cover so that a
reader can tell they are stale after more episodes were appended.
"""

from __future__ import annotations

import numpy as np
import torch
import zarr

from kstar_rl.data.encoding import is_image

STAT_NAMES = ("min", "max", "mean", "std")
BLOCK_ROWS = 1 << 16


def is_statistic_key(array: zarr.Array) -> bool:
    """Floating-point and integer arrays get statistics; images and booleans do not."""
    dtype = np.dtype(array.dtype)
    return dtype.kind in "fiu" and not is_image(dtype, tuple(array.shape[1:]))


def array_statistics(array: zarr.Array, rows: int) -> dict[str, list]:
    """min, max, mean, std over the first ``rows`` rows, per feature (shape = frame shape)."""
    if rows <= 0:
        raise ValueError("statistics of an empty array are undefined")
    count, total, squares = 0, 0.0, 0.0
    low = high = None
    for start in range(0, rows, BLOCK_ROWS):
        block = np.asarray(array[start : min(start + BLOCK_ROWS, rows)], dtype=np.float64)
        count += len(block)
        total = total + block.sum(axis=0)
        squares = squares + np.square(block).sum(axis=0)
        low = block.min(axis=0) if low is None else np.minimum(low, block.min(axis=0))
        high = block.max(axis=0) if high is None else np.maximum(high, block.max(axis=0))
    mean = total / count
    std = np.sqrt(np.maximum(squares / count - np.square(mean), 0.0))
    return {"min": low.tolist(), "max": high.tolist(), "mean": mean.tolist(), "std": std.tolist()}


def as_tensors(stats: dict[str, dict[str, list]]) -> dict[str, dict[str, torch.Tensor]]:
    """The stored lists as float32 tensors, keyed like the data (``"rgb/front"`` paths)."""
    return {
        key: {name: torch.tensor(values[name], dtype=torch.float32) for name in STAT_NAMES}
        for key, values in stats.items()
    }
