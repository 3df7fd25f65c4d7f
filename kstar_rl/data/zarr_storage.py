"""`ZarrStorage`: a TorchRL `Storage` over a Zarr demonstration store (layout: `layout.py`).

Rows are frames (control steps) of all episodes, concatenated; ``get`` returns a `TensorDict`
whose keys mirror ``data/`` (nested groups -> nested keys). Writing happens one whole episode
at a time, and ``meta/episode_ends`` is written last, so a reader (or a crash) never sees half
an episode: rows past the last committed end are ignored, and a writer that reopens the store
drops them before appending. Two read modes: lazy (default; decoded chunks cached under a byte
budget, memory flat however large the store) and ``cache=True`` (everything decompressed once
into memory, for small datasets). Local paths and any fsspec URL that zarr opens work.

Example (an in-memory store; a collected one is opened by its path, e.g.
``ZarrStorage("data/demos/lift_ball.zarr", cache=True)``):
    >>> from torchrl.data import ReplayBuffer, SliceSampler
    >>> attributes = {"robot": "panda", "task": "lift_ball", "control_rate": 50}
    >>> writer = ZarrStorage("memory://example/lift_ball.zarr", mode="w", attributes=attributes)
    >>> writer.append_episode({"joint_pos": np.zeros((20, 14), np.float32)}, keyframes=[19])
    0
    >>> storage = ZarrStorage("memory://example/lift_ball.zarr", cache=True)
    >>> sampler = SliceSampler(slice_len=8, ends=storage.episode_end_mask(), cache_values=True,
    ...                        truncated_key=None, init_key=None)  # None: no extra reads
    >>> rb = ReplayBuffer(storage=storage, sampler=sampler, batch_size=64,
    ...                   collate_fn=already_batched)
    >>> rb.sample()["joint_pos"].shape
    torch.Size([64, 14])

``get`` already returns a batched TensorDict, so replay buffers take ``collate_fn=already_batched``.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import zarr
from tensordict import TensorDict, TensorDictBase
from torchrl.data.replay_buffers.storages import Storage

from kstar_rl.data import layout
from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.encoding import (
    CHUNK_KEY_ENCODING,
    chunk_rows,
    compressors,
    shard_rows,
    stored_dtype,
)
from kstar_rl.data.keyframes import KeyframeRule, discover_keyframes
from kstar_rl.data.layout import StoreError
from kstar_rl.data.statistics import array_statistics, as_tensors, is_statistic_key
from kstar_rl.data.validation import (
    check_keyframes,
    chunk_gaps,
    committed_episode_ends,
    undecodable_chunks,
)
from kstar_rl.keys import EPISODE, GRIPPER_COMMAND, IMAGE_MODALITIES, JOINT_POS, JOINT_VEL

MODES = ("r", "a", "w")
DEFAULT_CACHE_BYTES = 256 << 20
META_CHUNK = 4096
DUMP_FILE = "zarr_storage.json"  # what `ZarrStorage.dumps` writes
# the dense keys keyframe discovery reads (an episode without them needs explicit keyframes)
KEYFRAME_KEYS = (JOINT_VEL, JOINT_POS, GRIPPER_COMMAND)


def already_batched(batch: TensorDict) -> TensorDict:
    """The replay buffers' ``collate_fn`` for this storage: its samples are already batched."""
    return batch


class ZarrStorage(Storage):
    """A demonstration store as a TorchRL storage.

    Args:
        store: a local path or a URL zarr understands (``memory://``, ``s3://`` ...).
        mode: ``"r"`` read only (default), ``"a"`` read and append (created if missing),
            ``"w"`` create, replacing what is there.
        cache: decompress every array into memory once (small datasets, fastest sampling).
        max_cache_bytes: budget of decoded chunks kept by the lazy reader.
        attributes: dataset attributes of a new store: ``robot``, ``task``, ``control_rate``
            (Hz) and optionally ``instruction``; plus any JSON-serialisable extras.
        storage_options: passed to fsspec for URLs.
        keyframe_rule: the rule used when an appended episode comes without keyframes.

    Attributes:
        image_column: None (default), or the window column whose images a ``[B, W]`` `get`
            reads for every column (`keyframe_replay_buffer(image_history=False)` sets it).
    """

    def __init__(
        self,
        store: str | os.PathLike,
        mode: str = "r",
        *,
        cache: bool = False,
        max_cache_bytes: int = DEFAULT_CACHE_BYTES,
        attributes: Mapping[str, Any] | None = None,
        storage_options: Mapping[str, Any] | None = None,
        keyframe_rule: KeyframeRule | None = None,
    ):
        if mode not in MODES:
            raise StoreError(f"mode must be one of {MODES}, got {mode!r}")
        super().__init__(max_size=sys.maxsize)
        self.store_path = os.fspath(store)
        self.mode = mode
        self.cache = bool(cache)
        self.max_cache_bytes = int(max_cache_bytes)
        self.image_column: int | None = None
        self.storage_options = dict(storage_options or {})
        self._given_rule = keyframe_rule
        self.keyframe_rule = keyframe_rule or KeyframeRule()
        self._open(attributes)

    # -- opening ---------------------------------------------------------------------------
    def _open(self, attributes: Mapping[str, Any] | None) -> None:
        options = {"storage_options": self.storage_options} if self.storage_options else {}
        try:
            existing = self.mode != "w"
            self._root = zarr.open_group(
                self.store_path, mode="r" if self.mode == "r" else "r+", **options
            )
        except FileNotFoundError:  # zarr's GroupNotFoundError is one too
            if self.mode == "r":
                raise StoreError(f"no demonstration store at {self.store_path!r}") from None
            existing = False
        if not existing:
            # one write creates the root with this library's attributes: a store is either
            # absent or marked as ours, never an unmarked group (a crash between the two)
            # (mode "a" creates without deleting what a folder that is not a group holds)
            info = self._new_info(attributes)
            self._root = zarr.open_group(
                self.store_path,
                mode="w" if self.mode == "w" else "a",
                attributes={layout.ATTRIBUTES_KEY: info},
                **options,
            )
        info = dict(self._root.attrs.get(layout.ATTRIBUTES_KEY, {}))
        # creation writes the attributes first, so a half-created store is never foreign
        self.foreign = not info and layout.DATA_GROUP in self._root
        if self.foreign:
            if self.mode != "r":
                raise StoreError(
                    f"{self.store_path!r} is a foreign (Diffusion-Policy) store: open it with "
                    "mode='r'; write this project's stores with mode='a'"
                )
        elif not info:
            if self.mode == "r":
                raise StoreError(
                    f"{self.store_path!r} is not a demonstration store: it has neither "
                    f"'{layout.ATTRIBUTES_KEY}' attributes nor a '{layout.DATA_GROUP}' group"
                )
            info = self._create(attributes)
        version = info.get("format_version") if not self.foreign else None
        if not self.foreign and version != layout.FORMAT_VERSION:
            raise StoreError(
                f"{self.store_path!r} has format version {version!r}; this library reads "
                f"version {layout.FORMAT_VERSION}"
            )
        self._info = info
        self._reader = ChunkedReader(self.max_cache_bytes, source=self.store_path)
        self._arrays: dict[str, zarr.Array] = {}
        if not self.foreign and not self._layout_complete():
            if self.mode == "r":  # creation was interrupted: no episode can have been written
                self._open_empty()
                return
            self._complete_layout()
        self._data = self._root[layout.DATA_GROUP]
        self._collect_arrays(self._data, "")
        if not self.foreign:
            self._keep_registered_arrays()
        self._check_registered_keys()
        self._load_meta()
        stored_rule = {k: v for k, v in info.get("keyframe_rule", {}).items() if k != "rewriting"}
        if self._given_rule is None and stored_rule:
            self.keyframe_rule = KeyframeRule(**stored_rule)
        if getattr(self, "_rewrite_pending", False):
            self.rewrite_keyframes(self.keyframe_rule)
        self._cached: TensorDict | None = self._read_all() if self.cache else None

    def _create(self, attributes: Mapping[str, Any] | None) -> dict:
        """Mark an existing empty group as a store (its attributes); `_complete_layout` then
        adds the groups and meta arrays, and the next writer redoes it if it was cut short."""
        info = self._new_info(attributes)
        self._root.attrs[layout.ATTRIBUTES_KEY] = info
        return info

    def _new_info(self, attributes: Mapping[str, Any] | None) -> dict:
        attributes = dict(attributes or {})
        missing = [k for k in layout.REQUIRED_ATTRIBUTES if k not in attributes]
        if missing:
            raise StoreError(
                f"creating a store at {self.store_path!r} needs the attributes {missing} "
                f"(required: {list(layout.REQUIRED_ATTRIBUTES)})"
            )
        return {
            "format_version": layout.FORMAT_VERSION,
            "instruction": "",
            **attributes,
            "keys": {},
            "keyframe_rule": vars(self.keyframe_rule),
            "chunks_complete": True,  # every chunk is stored: a missing one is damage
        }

    def _layout_complete(self) -> bool:
        meta = self._root.get(layout.META_GROUP)
        return (
            layout.DATA_GROUP in self._root
            and meta is not None
            and all(name in meta for name in layout.META_ARRAYS)
        )

    def _complete_layout(self) -> None:
        """Create whatever of ``data/``, ``meta/`` and the meta arrays is missing."""
        self._root.require_group(layout.DATA_GROUP)
        meta = self._root.require_group(layout.META_GROUP)
        for name in layout.META_ARRAYS:
            if name not in meta:
                meta.create_array(
                    name,
                    shape=(0,),
                    chunks=(META_CHUNK,),
                    dtype="int64",
                    fill_value=layout.UNCOMMITTED,
                )

    def _open_empty(self) -> None:
        """A read-only view of a store whose creation stopped before any episode."""
        self._data = None
        self._meta = {}
        self._ends = self._seeds = self._keyframes = self._keyframe_ends = np.zeros(0, np.int64)
        self._length = 0
        self._rewrite_pending = False
        self._cached = self._read_all() if self.cache else None

    def _keep_registered_arrays(self) -> None:
        """Drop arrays the keys do not register: leftovers of a first episode whose array
        creation was cut short (`_register_keys` replaces them). Writers store every chunk,
        even one equal to the fill value, so that a missing chunk always means damage."""
        registered = self._info.get("keys", {})
        self._arrays = {p: a for p, a in self._arrays.items() if p in registered}
        if self.mode != "r":
            self._arrays = {p: _storing_every_chunk(a) for p, a in self._arrays.items()}

    def _collect_arrays(self, group: zarr.Group, prefix: str) -> None:
        for name, member in group.members():
            path = f"{prefix}{name}"
            if isinstance(member, zarr.Array):
                self._arrays[path] = member
            else:
                self._collect_arrays(member, f"{path}/")

    def _check_registered_keys(self) -> None:
        for path in self._info.get("keys", {}):
            if path not in self._arrays:
                raise StoreError(
                    f"{self.store_path!r}: key {path!r} is registered but "
                    f"'{layout.DATA_GROUP}/{path}' is missing"
                )

    def _load_meta(self) -> None:
        meta = self._root.get(layout.META_GROUP)
        if meta is None or layout.EPISODE_ENDS not in meta:
            raise StoreError(
                f"{self.store_path!r} has no '{layout.META_GROUP}/{layout.EPISODE_ENDS}'"
            )
        self._ends = committed_episode_ends(meta[layout.EPISODE_ENDS], self.store_path)
        committed = len(self._ends)
        self._length = int(self._ends[-1]) if committed else 0
        for path, array in self._arrays.items():
            if array.shape[0] < self._length:
                raise StoreError(
                    f"{self.store_path!r}: '{layout.DATA_GROUP}/{path}' has {array.shape[0]} "
                    f"rows but '{layout.META_GROUP}/{layout.EPISODE_ENDS}' ends at {self._length}"
                )
        self._seeds = np.full(committed, -1, dtype=np.int64)
        self._keyframes: np.ndarray | None = None
        self._keyframe_ends: np.ndarray | None = None
        if self.foreign:
            return
        arrays = {name: meta[name] for name in layout.META_ARRAYS}
        self._meta = arrays
        self._rewrite_pending = bool(self._info.get("keyframe_rule", {}).get("rewriting"))
        if self._rewrite_pending:
            if self.mode == "r":
                raise StoreError(
                    f"{self.store_path!r}: a keyframe rewrite was interrupted; opening it with "
                    "mode='a' redoes it"
                )
            self._seeds = np.asarray(arrays[layout.EPISODE_SEED][:committed], dtype=np.int64)
            return  # _open redoes the rewrite
        for name in (layout.EPISODE_SEED, layout.KEYFRAME_ENDS):
            if arrays[name].shape[0] < committed:
                raise StoreError(
                    f"{self.store_path!r}: '{layout.META_GROUP}/{name}' has "
                    f"{arrays[name].shape[0]} entries but {committed} episodes are committed"
                )
        self._seeds = np.asarray(arrays[layout.EPISODE_SEED][:committed], dtype=np.int64)
        self._keyframe_ends = np.asarray(arrays[layout.KEYFRAME_ENDS][:committed], np.int64)
        n_keyframes = int(self._keyframe_ends[-1]) if committed else 0
        self._keyframes = np.asarray(arrays[layout.KEYFRAME_INDEX][:n_keyframes], np.int64)
        if len(self._keyframes) < n_keyframes:
            raise StoreError(
                f"{self.store_path!r}: '{layout.META_GROUP}/{layout.KEYFRAME_INDEX}' has "
                f"{len(self._keyframes)} entries but keyframe_ends needs {n_keyframes}"
            )
        check_keyframes(self._keyframes, self._keyframe_ends, self._ends, self.store_path)
        if self._info.get("chunks_complete"):
            gaps = chunk_gaps(self._arrays, self._length, self.store_path, single_frame=False)
            if gaps:
                raise StoreError(gaps[0])

    # -- dataset-level information ---------------------------------------------------------
    @property
    def attributes(self) -> dict[str, Any]:
        """robot, task, instruction, control_rate, format_version and any extras."""
        skip = ("keys", "statistics")
        return {k: v for k, v in self._info.items() if k not in skip}

    @property
    def keys(self) -> list[str | tuple[str, ...]]:
        """The data keys (nested keys as tuples)."""
        return [layout.path_to_key(p) for p in self._arrays]

    def frame_shape(self, key: str | tuple[str, ...]) -> tuple[int, ...]:
        """The shape of one frame of ``key`` (``("rgb", "front")`` -> ``(H, W, 3)``)."""
        path = layout.key_to_path(key)
        if path not in self._arrays:
            raise KeyError(f"{self.store_path!r} has no key {key!r}")
        return tuple(self._arrays[path].shape[1:])

    def frame_dtype(self, key: str | tuple[str, ...]) -> np.dtype:
        """The dtype ``key``'s frames were appended in (and are read back in)."""
        path = layout.key_to_path(key)
        if path not in self._arrays:
            raise KeyError(f"{self.store_path!r} has no key {key!r}")
        spec = self._info.get("keys", {}).get(path)
        return np.dtype(spec["dtype"]) if spec else self._arrays[path].dtype

    def read_rows(self, key: str | tuple[str, ...], start: int, stop: int) -> np.ndarray:
        """Committed rows ``[start, stop)`` of one key, decoded, without caching them."""
        path = layout.key_to_path(key)
        if path not in self._arrays:
            raise KeyError(f"{self.store_path!r} has no key {key!r}")
        if not 0 <= start <= stop <= self._length:
            raise IndexError(f"rows [{start}, {stop}) are outside [0, {self._length})")
        return self._as_given(path, self._reader.decode(path, self._arrays[path], start, stop))

    @property
    def n_episodes(self) -> int:
        return len(self._ends)

    @property
    def revision(self) -> int:
        """A counter that grows with every write (episodes, keyframes): what caches derived
        from the contents (`KeyframeWindowSampler`'s window table) key on. It is TorchRL's
        `Storage` revision, which the writes here bump as TorchRL's own storages do."""
        return int(self._mutation_revision)

    @property
    def episode_ends(self) -> np.ndarray:
        """Exclusive end frame of each committed episode."""
        return self._ends.copy()

    @property
    def episode_seeds(self) -> np.ndarray:
        """The env seed of each committed episode (-1 where unknown)."""
        return self._seeds.copy()

    def episode_bounds(self, episode: int) -> tuple[int, int]:
        """[start, stop) frames of ``episode``."""
        if not 0 <= episode < self.n_episodes:
            raise IndexError(f"episode {episode} out of range: the store has {self.n_episodes}")
        start = int(self._ends[episode - 1]) if episode else 0
        return start, int(self._ends[episode])

    def episode_end_mask(self) -> torch.Tensor:
        """[len] bool, True at each episode's last frame: ``SliceSampler(ends=...)``."""
        mask = torch.zeros(len(self), dtype=torch.bool)
        mask[torch.as_tensor(self._ends - 1)] = True
        return mask

    def keyframes(self, episode: int | None = None) -> np.ndarray:
        """Global frame indices of the keyframes of one episode, or of all of them."""
        if self._keyframes is None:
            raise StoreError(
                f"{self.store_path!r} stores no keyframes (a foreign store): compute them "
                "with kstar_rl.data.discover_keyframes"
            )
        if episode is None:
            return self._keyframes.copy()
        self.episode_bounds(episode)
        start = int(self._keyframe_ends[episode - 1]) if episode else 0
        return self._keyframes[start : int(self._keyframe_ends[episode])].copy()

    def discover_keyframes(self, rule: KeyframeRule | None = None) -> list[np.ndarray]:
        """Keyframes of every episode recomputed from the dense data (episode-local indices)."""
        missing = [k for k in KEYFRAME_KEYS if k not in self._arrays]
        if missing:
            raise StoreError(f"{self.store_path!r} lacks {missing} to discover keyframes")
        rule = rule or self.keyframe_rule
        out = []
        for episode in range(self.n_episodes):
            start, stop = self.episode_bounds(episode)
            dense = [self._arrays[k][start:stop] for k in KEYFRAME_KEYS]
            out.append(discover_keyframes(*dense, rule))
        return out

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

    def statistics(self, write: bool = True) -> dict[str, dict[str, torch.Tensor]]:
        """min / max / mean / std per numeric key (paths like ``"tcp_pose"``); camera images
        (rgb, depth, points) have none: the vision encoder scales them itself.

        Stored statistics are used while they cover every committed frame; otherwise they are
        recomputed by streaming over the store (and written back when ``write`` and writable).
        """
        stored = self._info.get("statistics")
        if stored and stored.get("frames") == len(self):
            return as_tensors(stored["keys"])
        if len(self) == 0:
            raise StoreError(f"{self.store_path!r} is empty: no statistics")
        keys = {
            path: array_statistics(array, len(self), self.store_path)
            for path, array in self._arrays.items()
            if is_statistic_key(array) and path.split("/")[0] not in IMAGE_MODALITIES
        }
        if write and self.mode != "r":
            self._set_info(statistics={"frames": len(self), "keys": keys})
        return as_tensors(keys)

    def verify(self) -> list[str]:
        """Every chunk of the committed rows present (images included) and decodable; the
        problems found (empty: the store is whole). Opening already checked the metadata and
        the other arrays' chunks (`kstar_rl.data.validation`); this reads everything, so it
        takes one pass over the data. ``python -m kstar_rl.data.verify STORE`` runs it."""
        gaps = (
            chunk_gaps(self._arrays, self._length, self.store_path)
            if self._info.get("chunks_complete")
            else []
        )
        return gaps + undecodable_chunks(self._arrays, self._length, self._reader)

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

    # -- writing ---------------------------------------------------------------------------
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

    # -- TorchRL Storage API ---------------------------------------------------------------
    def __len__(self) -> int:
        return self._length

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
        self._check_episode(arrays)
        arrays = {path: self._as_stored(path, value) for path, value in arrays.items()}
        for path, value in arrays.items():
            _write_rows(self._arrays[path], rows, value)
        self._reader.clear()
        if self._cached is not None:
            given = {p: self._as_given(p, v) for p, v in arrays.items()}
            self._cached[torch.as_tensor(rows)] = _to_tensordict(given, (len(rows),))
        self._bump_mutation_revision()

    def _rows(self, index, allow_past_end: bool = False) -> tuple[np.ndarray, tuple[int, ...]]:
        """Flat int64 rows and the index's shape; negative indices count from the end."""
        n = len(self)
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        if isinstance(index, slice):
            rows = np.arange(*index.indices(n), dtype=np.int64)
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
        rows = rows.astype(np.int64).reshape(-1)
        rows = np.where(rows < 0, rows + n, rows)
        if len(rows) and (rows.min() < 0 or (not allow_past_end and rows.max() >= n)):
            bad = rows[(rows < 0) | (rows >= n)][0]
            raise IndexError(f"row {bad} is out of range for a store of {n} frames")
        return rows, shape

    def _read_all(self) -> TensorDict:
        values = {
            p: self._as_given(p, self._reader.decode(p, a, 0, self._length))
            for p, a in self._arrays.items()
        }
        return _to_tensordict(values, (self._length,))

    def _as_stored(self, path: str, values: np.ndarray) -> np.ndarray:
        return np.asarray(values).astype(self._arrays[path].dtype, copy=False)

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

    def state_dict(self) -> dict[str, Any]:
        """Where the data is and how much of it this storage saw (the data stays on disk)."""
        return {"store": self.store_path, "episodes": self.n_episodes, "frames": len(self)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Check the store still holds what the checkpointed storage saw."""
        if _location(state_dict.get("store")) != _location(self.store_path):
            raise StoreError(
                f"state_dict is for store {state_dict.get('store')!r}, not {self.store_path!r}"
            )
        episodes = int(state_dict["episodes"])
        if episodes > self.n_episodes:
            raise StoreError(
                f"the checkpoint saw {episodes} episodes, {self.store_path!r} has {self.n_episodes}"
            )

    def dumps(self, path) -> None:
        """``ReplayBuffer.dumps``: record which store, and how much of it, this buffer read
        (``<path>/zarr_storage.json``); the data itself stays in the store."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        (path / DUMP_FILE).write_text(json.dumps(self.state_dict(), indent=1))

    def loads(self, path) -> None:
        """``ReplayBuffer.loads``: refuse a dump of another store, or of more episodes than
        this store holds (`load_state_dict`), naming both."""
        dump = Path(path) / DUMP_FILE
        if not dump.is_file():
            raise StoreError(f"{dump} is missing: {path} is not a dump of a ZarrStorage buffer")
        self.load_state_dict(json.loads(dump.read_text()))

    def _empty(self) -> None:
        """Delete every episode (``ReplayBuffer.empty()``); only in a writable mode."""
        self._require_writable()
        self._ends = np.zeros(0, dtype=np.int64)
        self._seeds = np.zeros(0, dtype=np.int64)
        self._keyframes = np.zeros(0, dtype=np.int64)
        self._keyframe_ends = np.zeros(0, dtype=np.int64)
        self._length = 0
        self._drop_uncommitted()
        self._cached = self._read_all() if self.cache else None
        self._bump_mutation_revision()

    def __getstate__(self):
        state = super().__getstate__()
        for name in ("_root", "_data", "_arrays", "_meta", "_reader", "_cached"):
            state.pop(name, None)
        return state

    def __setstate__(self, state):
        super().__setstate__(state)
        self.mode = "r"
        self._open(None)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.store_path!r}, mode={self.mode!r}, episodes="
            f"{self.n_episodes}, frames={len(self)}, cache={self.cache})"
        )


def _location(store) -> str | None:
    """A store's path made comparable: local paths absolute, URLs as they are."""
    if store is None or "://" in str(store):
        return store
    return os.path.abspath(store)


def _is_integer_tensor(index) -> bool:
    return (
        isinstance(index, torch.Tensor)
        and not index.is_floating_point()
        and (index.dtype != torch.bool)
    )


def _write_rows(array: zarr.Array, rows: np.ndarray, value: np.ndarray) -> None:
    """``array[rows] = value`` by runs of consecutive rows (Zarr 3.1 cannot write a sharded
    array by an integer selection); a row given twice keeps its last value, as NumPy does."""
    value = np.broadcast_to(value, (len(rows), *array.shape[1:]))
    last = {int(row): i for i, row in enumerate(rows.tolist())}
    order = np.array(sorted(last), dtype=np.int64)
    source = np.array([last[r] for r in order.tolist()], dtype=np.int64)
    breaks = np.flatnonzero(np.diff(order) != 1) + 1
    for run, taken in zip(np.split(order, breaks), np.split(source, breaks), strict=True):
        if len(run):
            array[int(run[0]) : int(run[-1]) + 1] = value[taken]


def _storing_every_chunk(array: zarr.Array) -> zarr.Array:
    return array.with_config({"write_empty_chunks": True})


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


def _to_tensordict(values: dict[str, np.ndarray], batch_size: tuple[int, ...]) -> TensorDict:
    out = TensorDict({}, batch_size=batch_size)
    for path, value in values.items():
        out.set(layout.path_to_key(path), torch.from_numpy(np.ascontiguousarray(value)))
    return out
