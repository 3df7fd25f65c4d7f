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
from kstar_rl.data.layout import StoreError

STAT_NAMES = ("min", "max", "mean", "std")
BLOCK_ROWS = 1 << 16


def is_statistic_key(array: zarr.Array) -> bool:
    """Floating-point and integer arrays get statistics; images and booleans do not."""
    dtype = np.dtype(array.dtype)
    return dtype.kind in "fiu" and not is_image(dtype, tuple(array.shape[1:]))


def array_statistics(array: zarr.Array, rows: int, source: str = "") -> dict[str, list]:
    """min, max, mean, std over the first ``rows`` rows, per feature (shape = frame shape).
    A block that fails to decode raises a `StoreError` naming ``source``, the array and rows."""
    if rows <= 0:
        raise ValueError("statistics of an empty array are undefined")
    count, total, squares = 0, 0.0, 0.0
    low = high = None
    for start in range(0, rows, BLOCK_ROWS):
        stop = min(start + BLOCK_ROWS, rows)
        try:
            block = np.asarray(array[start:stop], dtype=np.float64)
        except Exception as error:  # the codec's bare error: say where the damage is
            raise StoreError(
                f"{source!r}: array {array.path!r} rows {start}..{stop - 1} could not be read "
                f"for statistics ({type(error).__name__}: {error}); check the store with "
                "python -m kstar_rl.data.verify"
            ) from error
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


def as_lists(stats: dict[str, dict[str, torch.Tensor]]) -> dict[str, dict[str, list]]:
    """Tensors (or arrays) as nested lists, for JSON: the inverse of `as_tensors`."""
    return {key: {name: v.tolist() for name, v in s.items()} for key, s in stats.items()}


def merge_statistics(
    statistics: list[dict[str, dict[str, torch.Tensor]]], frames: list[int]
) -> dict[str, dict[str, torch.Tensor]]:
    """The statistics of several stores read as one dataset (``frames`` rows each): min of
    the mins, max of the maxes, frame-weighted mean and pooled std, over the keys that every
    store has with the same shape."""
    if len(statistics) != len(frames) or not statistics:
        raise ValueError("merge_statistics needs one frame count per statistics dict")
    if len(statistics) == 1:
        return statistics[0]
    weights = torch.tensor(frames, dtype=torch.float64)
    weights = weights / weights.sum()
    merged = {}
    for key, first in statistics[0].items():
        parts = [s.get(key) for s in statistics]
        if any(p is None or p["min"].shape != first["min"].shape for p in parts):
            continue
        stack = {n: torch.stack([p[n].double() for p in parts]) for n in STAT_NAMES}
        w = weights.reshape(-1, *([1] * first["min"].ndim))
        mean = (w * stack["mean"]).sum(0)
        second = (w * (stack["std"].square() + stack["mean"].square())).sum(0)
        merged[key] = {
            "min": stack["min"].amin(0).float(),
            "max": stack["max"].amax(0).float(),
            "mean": mean.float(),
            "std": (second - mean.square()).clamp(min=0).sqrt().float(),
        }
    return merged
