"""Writing a demonstration store: whole episodes appended atomically, rows overwritten in
place, attributes and keyframes rewritten (the `ZarrStorage` mixin for modes ``"a"``/``"w"``).

The commit rule: an episode's data rows and its meta entries are written first and
``meta/episode_ends`` last, so a reader or a crash never sees half an episode; a writer drops
uncommitted rows before it appends. The first episode fixes the keys, dtypes and frame shapes
(its arrays are registered in the attributes only once created); every later one must match.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import zarr
from tensordict import TensorDictBase

from kstar_rl.data import layout
from kstar_rl.data.encoding import (
    CHUNK_KEY_ENCODING,
    chunk_rows,
    compressors,
    shard_rows,
    stored_dtype,
)
from kstar_rl.data.keyframes import KEYFRAME_KEYS, KeyframeRule, discover_keyframes
from kstar_rl.data.layout import StoreError
from kstar_rl.data.store_opening import _storing_every_chunk
from kstar_rl.data.store_reading import _to_tensordict
from kstar_rl.keys import EPISODE


class StoreWriting:
    """`ZarrStorage`'s writes; every one bumps TorchRL's storage revision."""

    def set_attributes(self, **attributes: Any) -> None:
        """Add or change dataset attributes (JSON-serialisable values)."""
        reserved = {"format_version", "keys", "statistics"} & set(attributes)
        if reserved:
            raise StoreError(f"attributes {sorted(reserved)} are managed by the store")
        self._set_info(**attributes)

    def _set_info(self, **entries: Any) -> None:
        self._require_writable()
        self._info = {**self._info, **entries}
        self._root.attrs[layout.ATTRIBUTES_KEY] = self._info

    def rewrite_keyframes(self, rule: KeyframeRule | None = None) -> None:
        """Replace the stored keyframes with those of ``rule`` (default: the store's rule).

        Marked in the attributes while in progress: a store interrupted here refuses to open
        until this is run again.
        """
        self._require_writable()
        rule = rule or self.keyframe_rule
        episodes = self.discover_keyframes(rule)
        starts = np.concatenate([[0], self._ends[:-1]]).astype(np.int64)
        index = np.concatenate([k + s for k, s in zip(episodes, starts, strict=True)] or [[]])
        ends = np.cumsum([len(k) for k in episodes]).astype(np.int64)
        self._set_info(keyframe_rule={**vars(rule), "rewriting": True})
        self._meta[layout.KEYFRAME_INDEX].resize((len(index),))
        self._meta[layout.KEYFRAME_INDEX][:] = index.astype(np.int64)
        self._meta[layout.KEYFRAME_ENDS][:] = ends
        self._set_info(keyframe_rule=vars(rule))
        self.keyframe_rule = rule
        self._keyframes, self._keyframe_ends = index.astype(np.int64), ends
        self._bump_mutation_revision()

    def append_episode(
        self,
        frames: TensorDictBase | Mapping[str, Any],
        *,
        keyframes: np.ndarray | None = None,
        seed: int = -1,
    ) -> int:
        """Append one whole episode atomically; returns its index.

        Args:
            frames: ``[T]`` TensorDict or mapping of arrays (nested mappings or "a/b" keys).
                The first episode fixes the keys, dtypes and frame shapes of the store.
            keyframes: frame indices within the episode (default: discovered with
                ``keyframe_rule`` from joint_vel, joint_pos and gripper_command).
            seed: the env seed the episode was recorded from.
        """
        self._require_writable()
        arrays = _as_arrays(frames)
        arrays.pop(EPISODE, None)  # computed by the store (`get`), not data: frames it returned
        length = _common_length(arrays)
        self._check_episode(arrays)
        if keyframes is None:
            missing = [k for k in KEYFRAME_KEYS if k not in arrays]
            if missing:
                raise StoreError(
                    f"episode has no keyframes and lacks {missing} to discover them: pass "
                    "keyframes="
                )
            keyframes = discover_keyframes(*(arrays[k] for k in KEYFRAME_KEYS), self.keyframe_rule)
        keyframes = np.asarray(keyframes, dtype=np.int64).reshape(-1)
        if len(keyframes) and (
            keyframes.min() < 0 or keyframes.max() >= length or np.any(np.diff(keyframes) <= 0)
        ):
            raise StoreError(
                f"keyframes must increase strictly within [0, {length}), got {keyframes.tolist()}"
            )
        self._drop_uncommitted()
        if not self._info["keys"]:
            self._register_keys(arrays)
        start = self._length
        arrays = {path: self._as_stored(path, value) for path, value in arrays.items()}
        for path, value in arrays.items():
            self._arrays[path].append(value, axis=0)
        n_keyframes = len(self._keyframes) + len(keyframes)
        self._meta[layout.EPISODE_SEED].append(np.array([seed], dtype=np.int64))
        self._meta[layout.KEYFRAME_INDEX].append(keyframes + start)
        self._meta[layout.KEYFRAME_ENDS].append(np.array([n_keyframes], dtype=np.int64))
        self._meta[layout.EPISODE_ENDS].append(np.array([start + length], dtype=np.int64))
        # committed: update the in-memory view
        self._ends = np.append(self._ends, start + length)
        self._seeds = np.append(self._seeds, seed)
        self._keyframes = np.append(self._keyframes, keyframes + start)
        self._keyframe_ends = np.append(self._keyframe_ends, n_keyframes)
        self._length = start + length
        if self._cached is not None:
            added = _to_tensordict({p: self._as_given(p, v) for p, v in arrays.items()}, (length,))
            self._cached = added if start == 0 else torch.cat([self._cached, added])
        self._bump_mutation_revision()
        return self.n_episodes - 1

    def _register_keys(self, arrays: dict[str, np.ndarray]) -> None:
        """Create the first episode's arrays, then register them (the keys are the commit:
        arrays left by a creation cut short are unregistered and replaced here)."""
        for name in list(self._data.keys()):
            del self._data[name]
        self._arrays = {}
        for path, value in arrays.items():
            frame_shape = tuple(value.shape[1:])
            dtype = stored_dtype(path, value.dtype)
            shard = shard_rows(path, dtype, frame_shape)
            created = self._data.create_array(
                path,
                shape=(0, *frame_shape),
                chunks=(chunk_rows(path, dtype, frame_shape), *frame_shape),
                shards=None if shard is None else (shard, *frame_shape),
                dtype=dtype,
                compressors=compressors(path, dtype, frame_shape),
                chunk_key_encoding=CHUNK_KEY_ENCODING,
                overwrite=True,  # a leftover whose parent group's metadata never landed
            )
            self._arrays[path] = _storing_every_chunk(created)
        keys = {p: {"dtype": str(v.dtype), "shape": list(v.shape[1:])} for p, v in arrays.items()}
        for path, value in arrays.items():
            if stored_dtype(path, value.dtype) != value.dtype:
                keys[path]["stored_dtype"] = str(stored_dtype(path, value.dtype))
        self._set_info(keys=keys)

    def _check_episode(self, arrays: dict[str, np.ndarray]) -> None:
        registered = self._info.get("keys", {})
        for path, value in arrays.items():
            if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
                frame = int(np.flatnonzero(~np.isfinite(value.reshape(len(value), -1)).all(1))[0])
                raise StoreError(f"episode key {path!r} is not finite (first at frame {frame})")
            if value.dtype.kind not in "fiub":
                raise StoreError(f"episode key {path!r} has unsupported dtype {value.dtype}")
        if not registered:
            return
        missing, extra = set(registered) - set(arrays), set(arrays) - set(registered)
        if missing or extra:
            raise StoreError(
                f"episode keys differ from the store's: missing {sorted(missing)}, "
                f"unexpected {sorted(extra)}"
            )
        for path, value in arrays.items():
            spec = registered[path]
            if str(value.dtype) != spec["dtype"] or list(value.shape[1:]) != spec["shape"]:
                raise StoreError(
                    f"episode key {path!r} is {value.dtype}{list(value.shape[1:])}, the store "
                    f"holds {spec['dtype']}{spec['shape']}"
                )

    def _drop_uncommitted(self) -> None:
        """Cut every array back to the committed episodes (rows of an interrupted write)."""
        for array in self._arrays.values():
            if array.shape[0] != self._length:
                array.resize((self._length, *array.shape[1:]))
        sizes = {
            layout.EPISODE_SEED: self.n_episodes,
            layout.KEYFRAME_INDEX: len(self._keyframes),
            layout.KEYFRAME_ENDS: self.n_episodes,
            layout.EPISODE_ENDS: self.n_episodes,
        }
        for name, size in sizes.items():
            if self._meta[name].shape[0] != size:
                self._meta[name].resize((size,))
        self._reader.clear()

    def _require_writable(self) -> None:
        if self.mode == "r":
            raise StoreError(f"{self.store_path!r} is open read-only (mode='r')")

    def set(self, cursor, data, *, set_cursor: bool = True):
        """Overwrite committed rows in place, or append ``data`` as one episode at the end."""
        self._require_writable()
        rows, _ = self._rows(cursor, allow_past_end=True)
        if len(rows) and rows.min() >= len(self):
            if not np.array_equal(rows, np.arange(len(self), len(self) + len(rows))):
                raise StoreError(
                    f"rows past the end must continue the store at {len(self)} contiguously "
                    f"(one whole episode), got {rows[:5].tolist()}..."
                )
            self.append_episode(data)
            return
        if len(rows) and rows.max() >= len(self):
            raise StoreError(f"cannot write across the end of the store ({len(self)} rows)")
        arrays = _as_arrays(data)
        arrays.pop(EPISODE, None)  # computed, not written
        length = _common_length(arrays)
        if length != len(rows):
            raise StoreError(f"data holds {length} rows, the cursor names {len(rows)}")
        self._check_episode(arrays)
        arrays = {path: self._as_stored(path, value) for path, value in arrays.items()}
        self._drop_statistics()  # first: a write killed halfway leaves none to be reused
        for path, value in arrays.items():
            _write_rows(self._arrays[path], rows, value)
        self._reader.clear()
        if self._cached is not None:  # torch leaves which of two writes of a row wins open
            order, source = _last_write_of_each_row(rows)
            given = {p: self._as_given(p, v[source]) for p, v in arrays.items()}
            self._cached[torch.as_tensor(order)] = _to_tensordict(given, (len(order),))
        self._bump_mutation_revision()

    def _empty(self) -> None:
        """Delete every episode (``ReplayBuffer.empty()``); only in a writable mode."""
        self._require_writable()
        self._drop_statistics()  # an emptied store refilled to the same length is new data
        self._ends = np.zeros(0, dtype=np.int64)
        self._seeds = np.zeros(0, dtype=np.int64)
        self._keyframes = np.zeros(0, dtype=np.int64)
        self._keyframe_ends = np.zeros(0, dtype=np.int64)
        self._length = 0
        # the commit point first: a kill after it leaves an empty store, not ends past the rows
        self._meta[layout.EPISODE_ENDS].resize((0,))
        self._drop_uncommitted()
        self._cached = self._read_all() if self.cache else None
        self._bump_mutation_revision()

    def _drop_statistics(self) -> None:
        """Forget the stored statistics: they cover the rows as they were."""
        if self._info.get("statistics"):
            self._set_info(statistics=None)

    def _as_stored(self, path: str, values: np.ndarray) -> np.ndarray:
        return np.asarray(values).astype(self._arrays[path].dtype, copy=False)


def _write_rows(array: zarr.Array, rows: np.ndarray, value: np.ndarray) -> None:
    """``array[rows] = value`` by runs of consecutive rows (Zarr 3.1 cannot write a sharded
    array by an integer selection); a row given twice keeps its last value, as NumPy does."""
    value = np.broadcast_to(value, (len(rows), *array.shape[1:]))
    order, source = _last_write_of_each_row(rows)
    breaks = np.flatnonzero(np.diff(order) != 1) + 1
    for run, taken in zip(np.split(order, breaks), np.split(source, breaks), strict=True):
        if len(run):
            array[int(run[0]) : int(run[-1]) + 1] = value[taken]


def _last_write_of_each_row(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct ``rows`` ascending, and for each the position of its last occurrence in
    ``rows``: a row given twice keeps its last value, as NumPy's ``a[rows] = v`` does."""
    last = {int(row): i for i, row in enumerate(rows.tolist())}
    order = np.array(sorted(last), dtype=np.int64)
    return order, np.array([last[r] for r in order.tolist()], dtype=np.int64)


def _as_arrays(frames) -> dict[str, np.ndarray]:
    """Episode frames -> {"a/b": numpy array}."""
    if isinstance(frames, TensorDictBase):
        out = {}
        for key in frames.keys(include_nested=True, leaves_only=True):
            out[layout.key_to_path(key)] = frames.get(key).detach().cpu().numpy()
        return out
    if not isinstance(frames, Mapping):
        raise StoreError(f"episode frames must be a TensorDict or a mapping, got {type(frames)}")
    out = {}
    for name, value in frames.items():
        if isinstance(value, Mapping):
            for sub, array in _as_arrays(value).items():
                out[f"{layout.key_to_path(name)}/{sub}"] = array
        else:
            if isinstance(value, torch.Tensor):
                value = value.detach().cpu().numpy()
            out[layout.key_to_path(tuple(str(name).split("/")))] = np.asarray(value)
    return out


def _common_length(arrays: dict[str, np.ndarray]) -> int:
    if not arrays:
        raise StoreError("an episode needs at least one key")
    lengths = {path: (a.shape[0] if a.ndim else None) for path, a in arrays.items()}
    values = set(lengths.values())
    if len(values) != 1 or None in values or 0 in values:
        raise StoreError(f"episode keys must share a non-empty time axis, got lengths {lengths}")
    return values.pop()
