"""Opening a demonstration store: creating it, completing a layout cut short, checking what
was committed (the `ZarrStorage` mixin that runs first, from ``__init__`` and unpickling).

A store is either absent or marked as this library's (its attributes are written with the
root group); a creation interrupted before the meta arrays is completed by the next writer
and read as empty; arrays the first episode's registration did not finish are dropped; the
committed episode ends, seeds and keyframes are read and checked against the data's rows
(`kstar_rl.data.validation`). A foreign (Diffusion Policy) store opens read only.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import zarr
from tensordict import TensorDict

from kstar_rl.data import layout
from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.keyframes import KeyframeRule
from kstar_rl.data.layout import StoreError
from kstar_rl.data.validation import check_keyframes, chunk_gaps, committed_episode_ends

META_CHUNK = 4096


class StoreOpening:
    """`ZarrStorage`'s opening (``_open``), with the state it sets up: ``_root``, ``_info``,
    ``_arrays``, ``_meta``, the committed ``_ends``/``_seeds``/``_keyframes``."""

    _cached: TensorDict | None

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
            if self._info.get("keys"):  # a first episode registered them: damage, not a
                # creation cut short; completing the layout would drop every episode
                raise StoreError(
                    f"{self.store_path!r} is damaged: {self._missing_layout()} missing, but "
                    "its keys are registered (an episode was written); not opened"
                )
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

    def _missing_layout(self) -> list[str]:
        """The groups and meta arrays of the layout that are absent."""
        meta = self._root.get(layout.META_GROUP)
        missing = [g for g in (layout.DATA_GROUP, layout.META_GROUP) if g not in self._root]
        if meta is not None:
            missing += [f"{layout.META_GROUP}/{n}" for n in layout.META_ARRAYS if n not in meta]
        return missing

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


def _storing_every_chunk(array: zarr.Array) -> zarr.Array:
    return array.with_config({"write_empty_chunks": True})
