"""`ZarrStorage`: a TorchRL `Storage` over a Zarr demonstration store (layout: `layout.py`).

Rows are frames (control steps) of all episodes, concatenated; ``get`` returns a `TensorDict`
whose keys mirror ``data/`` (nested groups -> nested keys). Writing happens one whole episode
at a time, and ``meta/episode_ends`` is written last, so a reader (or a crash) never sees half
an episode: rows past the last committed end are ignored, and a writer that reopens the store
drops them before appending. Two read modes: lazy (default; decoded chunks cached under a byte
budget, memory flat however large the store) and ``cache=True`` (everything decompressed once
into memory, for small datasets). Local paths and any fsspec URL that zarr opens work.
The class is the dataset-level view (attributes, episodes, keyframes, statistics, TorchRL's
state and dump hooks) over three mixins: opening (`store_opening`), reading (`store_reading`)
and writing (`store_writing`).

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
from tensordict import TensorDict
from torchrl.data.replay_buffers.storages import Storage

from kstar_rl.data import layout
from kstar_rl.data.keyframes import KEYFRAME_KEYS, KeyframeRule, discover_keyframes
from kstar_rl.data.layout import StoreError
from kstar_rl.data.statistics import array_statistics, as_tensors, is_statistic_key
from kstar_rl.data.store_opening import StoreOpening
from kstar_rl.data.store_reading import StoreReading
from kstar_rl.data.store_writing import StoreWriting
from kstar_rl.data.validation import chunk_gaps, undecodable_chunks
from kstar_rl.keys import IMAGE_MODALITIES

MODES = ("r", "a", "w")
DEFAULT_CACHE_BYTES = 256 << 20
DUMP_FILE = "zarr_storage.json"  # what `ZarrStorage.dumps` writes


def already_batched(batch: TensorDict) -> TensorDict:
    """The replay buffers' ``collate_fn`` for this storage: its samples are already batched."""
    return batch


class ZarrStorage(StoreOpening, StoreReading, StoreWriting, Storage):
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

    def __len__(self) -> int:
        return self._length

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
