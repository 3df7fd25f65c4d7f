"""Reading a demonstration store: `ZarrStorage.get` and its row arithmetic (the mixin
behind TorchRL's storage reads).

Two modes: lazy (decoded chunks cached under a byte budget, `kstar_rl.data.chunk_cache`) and
the in-memory copy (``cache=True``), whose hot path indexes a `TensorDict` directly. Values
come back in the dtype they were appended in (depth stored as float16 reads back float32).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from kstar_rl.data import layout
from kstar_rl.keys import EPISODE, IMAGE_MODALITIES


class StoreReading:
    """`ZarrStorage`'s reads (``get``, ``read_rows``, the in-memory copy)."""

    def read_rows(self, key: str | tuple[str, ...], start: int, stop: int) -> np.ndarray:
        """Committed rows ``[start, stop)`` of one key, decoded, without caching them."""
        path = layout.key_to_path(key)
        if path not in self._arrays:
            raise KeyError(f"{self.store_path!r} has no key {key!r}")
        if not 0 <= start <= stop <= self._length:
            raise IndexError(f"rows [{start}, {stop}) are outside [0, {self._length})")
        return self._as_given(path, self._reader.decode(path, self._arrays[path], start, stop))

    def get(self, index) -> TensorDict:
        """The frames at ``index``, plus ``episode`` (int64: each frame's episode index,
        computed from the episode ends, not stored): TorchRL's default trajectory key, so
        ``SliceSampler(num_slices=...)`` samples within episodes.

        With `image_column` set, a ``[B, W]`` index (windows of W frames) reads the image
        groups only at that column and shows that frame at every column of its row (a
        broadcast view, no copy): for a policy that sees the anchor's images alone, 6 of a
        7-frame window's image reads are saved (docs/performance.md)."""
        column = self.image_column
        if column is not None and _is_integer_tensor(index) and index.ndim == 2:
            images = [p for p in self._arrays if p.split("/", 1)[0] in IMAGE_MODALITIES]
            if images:
                return self._window_frames(index, column, images)
        return self._frames(index, list(self._arrays))

    def _window_frames(self, index: torch.Tensor, column: int, images: list[str]) -> TensorDict:
        if not -index.shape[1] <= column < index.shape[1]:
            raise IndexError(f"image_column {column} is outside windows of {index.shape[1]} frames")
        frames = self._frames(index, [p for p in self._arrays if p not in images])
        anchors = self._frames(index[:, column], images).exclude(EPISODE)
        frames.update(anchors.unsqueeze(1).expand(*index.shape))
        return frames

    def _frames(self, index, paths: list[str]) -> TensorDict:
        """`get` of the arrays at ``paths`` only."""
        if self._cached is not None and _is_integer_tensor(index):
            # the sampler's hot path: index the in-memory TensorDict directly
            n = len(self)
            if index.numel() and (int(index.min()) < -n or int(index.max()) >= n):
                raise IndexError(f"rows {index.min()}..{index.max()} out of range for {n} frames")
            rows = index.reshape(-1) % max(n, 1)
            return self._with_episode(self._gather(rows, index.shape, paths), rows, index.shape)
        rows, shape = self._rows(index)
        if self._cached is not None:
            if shape == (len(self),) and np.array_equal(rows, np.arange(len(self))):
                whole = self._cached.copy()  # storage[:] (SliceSampler's scan): no data copied
                whole = whole.select(*map(layout.path_to_key, paths), strict=False)
                return self._with_episode(whole, torch.as_tensor(rows), shape)
            frames = self._gather(torch.as_tensor(rows), shape, paths)
            return self._with_episode(frames, torch.as_tensor(rows), shape)
        unique, inverse = np.unique(rows, return_inverse=True)
        values = {}
        for path in paths:
            array = self._arrays[path]
            read = self._as_given(path, self._reader.read(path, array, unique))
            values[path] = np.take(read, inverse, axis=0)
        frames = _to_tensordict(values, (len(rows),)).reshape(shape)
        return self._with_episode(frames, torch.as_tensor(rows), shape)

    def _with_episode(self, frames: TensorDict, rows: torch.Tensor, shape) -> TensorDict:
        # NumPy's search: torch.searchsorted goes through the intra-op thread pool, which
        # cost ~7 ms a call (not ~3 us) while other threads held both cores
        episode = np.searchsorted(self._ends, rows.to(torch.int64).numpy(), side="right")
        frames.set(EPISODE, torch.from_numpy(episode).reshape(tuple(shape)))
        return frames

    def _gather(self, rows: torch.Tensor, shape: tuple[int, ...], paths: list[str]) -> TensorDict:
        """Rows of the in-memory copy; ``index_select`` is ~30x faster than fancy indexing
        for image rows on CPU (bench/data.py)."""
        cached = self._cached
        if len(paths) != len(self._arrays):
            cached = cached.select(*map(layout.path_to_key, paths), strict=False)
        return cached.apply(
            lambda t: t.index_select(0, rows).reshape((*shape, *t.shape[1:])),
            batch_size=torch.Size(shape),
        )

    def _rows(self, index, allow_past_end: bool = False) -> tuple[np.ndarray, tuple[int, ...]]:
        """Flat int64 rows and the index's shape; negative indices count from the end."""
        n = len(self)
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        if isinstance(index, slice):
            # a write may name rows past the end (an append): its slice is not cut at n
            past = allow_past_end and index.stop is not None and index.stop > n
            rows = np.arange(*index.indices(index.stop if past else n), dtype=np.int64)
        elif isinstance(index, range):
            rows = np.asarray(index, dtype=np.int64)
        else:
            if isinstance(index, torch.Tensor):
                index = index.detach().cpu().numpy()
            rows = np.asarray(index)
            if rows.dtype == bool:
                if rows.shape != (n,):
                    raise IndexError(f"a boolean index must have shape ({n},), got {rows.shape}")
                rows = np.flatnonzero(rows)
            elif rows.dtype.kind not in "iu":
                raise IndexError(f"storage index must be integers, got dtype {rows.dtype}")
        shape = rows.shape
        given = rows.astype(np.int64).reshape(-1)
        rows = np.where(given < 0, given + n, given)
        if len(rows) and (rows.min() < 0 or (not allow_past_end and rows.max() >= n)):
            bad = given[(rows < 0) | (rows >= n)][0]  # as the caller wrote it
            raise IndexError(f"row {bad} is out of range for a store of {n} frames")
        return rows, shape

    def _read_all(self) -> TensorDict:
        values = {
            p: self._as_given(p, self._reader.decode(p, a, 0, self._length))
            for p, a in self._arrays.items()
        }
        return _to_tensordict(values, (self._length,))

    def _as_given(self, path: str, values: np.ndarray) -> np.ndarray:
        """Stored values in the dtype they were appended in (depth maps are stored as
        float16: kstar_rl/data/encoding.py)."""
        spec = self._info.get("keys", {}).get(path)
        if spec is None or "stored_dtype" not in spec:
            return values
        return values.astype(spec["dtype"])

    def contains(self, item) -> bool:
        if isinstance(item, int):
            return -len(self) <= item < len(self)
        rows = torch.as_tensor(item)
        return (rows < len(self)) & (rows >= -len(self))


def _is_integer_tensor(index) -> bool:
    return (
        isinstance(index, torch.Tensor)
        and not index.is_floating_point()
        and (index.dtype != torch.bool)
    )


def _to_tensordict(values: dict[str, np.ndarray], batch_size: tuple[int, ...]) -> TensorDict:
    out = TensorDict({}, batch_size=batch_size)
    for path, value in values.items():
        out.set(layout.path_to_key(path), torch.from_numpy(np.ascontiguousarray(value)))
    return out
