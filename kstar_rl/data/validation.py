"""Checks that a demonstration store is whole, run when it opens (and by ``verify``).

A crash can leave only one kind of tail, and it is not damage: entries of a meta array that
were resized but never written read as its fill value, and rows past the last committed episode
end are ignored. Anything else that breaks the layout's rules (episode ends that are not
integers or not strictly increasing, keyframes outside their episode, chunks missing from the
committed rows) is damage, and opening refuses it with a `StoreError` that names the array
and the entries, instead of silently merging, dropping or zero-filling episodes.
"""

from __future__ import annotations

import numpy as np
import zarr
from zarr.core.sync import sync

from kstar_rl.data import layout
from kstar_rl.data.layout import StoreError

MAX_LISTED = 5  # damaged entries named in one message


def committed_episode_ends(ends: zarr.Array, store: str) -> np.ndarray:
    """The committed entries of ``meta/episode_ends``: integers, positive and strictly
    increasing, followed only by never-written entries (the array's fill value)."""
    name = f"'{layout.META_GROUP}/{layout.EPISODE_ENDS}'"
    if np.dtype(ends.dtype).kind not in "iu":
        raise StoreError(f"{store!r}: {name} must hold integers, got dtype {ends.dtype}")
    values = np.asarray(ends[:], dtype=np.int64)
    fill = ends.fill_value
    unwritten = values == (fill if fill is not None else layout.UNCOMMITTED)
    trailing = len(values) if unwritten.all() else int(np.argmin(unwritten[::-1]))
    values = values[: len(values) - trailing]
    previous = np.concatenate([[0], values[:-1]])
    bad = np.flatnonzero(values <= previous)
    if len(bad):
        shown = ", ".join(
            f"entry {k} is {values[k]} after {previous[k]}" for k in bad[:MAX_LISTED].tolist()
        )
        raise StoreError(
            f"{store!r}: {name} must be positive and strictly increasing; {shown} "
            f"({len(bad)} bad entr{'y' if len(bad) == 1 else 'ies'} of {len(values)})"
        )
    return values


def check_keyframes(
    index: np.ndarray, keyframe_ends: np.ndarray, episode_ends: np.ndarray, store: str
) -> None:
    """Each episode's keyframes lie inside it and strictly increase."""
    counts = np.diff(np.concatenate([[0], keyframe_ends]))
    if np.any(counts < 0):
        episode = int(np.flatnonzero(counts < 0)[0])
        raise StoreError(
            f"{store!r}: '{layout.META_GROUP}/{layout.KEYFRAME_ENDS}' decreases at episode "
            f"{episode} ({keyframe_ends[max(episode - 1, 0)]} -> {keyframe_ends[episode]})"
        )
    episode_of = np.repeat(np.arange(len(episode_ends)), counts)
    starts = np.concatenate([[0], episode_ends[:-1]])[episode_of]
    outside = (index < starts) | (index >= episode_ends[episode_of])
    inside_run = np.concatenate([[False], episode_of[1:] == episode_of[:-1]])
    backwards = inside_run & (np.diff(index, prepend=index[:1]) <= 0)
    bad = np.flatnonzero(outside | backwards)
    if len(bad):
        k = int(bad[0])
        episode = int(episode_of[k])
        raise StoreError(
            f"{store!r}: '{layout.META_GROUP}/{layout.KEYFRAME_INDEX}' entry {k} is frame "
            f"{index[k]}, but episode {episode} spans frames [{starts[k]}, "
            f"{episode_ends[episode]}) and its keyframes must increase strictly"
        )


def missing_chunks(array: zarr.Array, rows: int) -> list[tuple[int, int]]:
    """Row ranges [first, end) of the first ``rows`` rows whose chunk is not in the store.

    Zarr reads an absent chunk as its fill value, so a deleted chunk file would pass for data;
    only stores written with every chunk stored (``chunks_complete``) can be checked this way.
    A sharded array is checked file by file: its shards.
    """
    step = rows_per_file(array)
    expected = -(-rows // step)
    if expected == 0:
        return []
    # "c/<i>/..." or "c.<i>...." (kstar_rl.data.encoding.CHUNK_KEY_ENCODING), as named
    separator = getattr(array.metadata.chunk_key_encoding, "separator", "/")
    folder = array.store_path.path.rstrip("/") + "/"  # a local store lists folders
    prefix = folder + "c" + separator
    stored = set()
    for key in sync(_listed(array.store_path.store, folder)):
        if not key.startswith(prefix):
            continue
        first = key[len(prefix) :].split(separator, 1)[0]
        if first.isdigit():
            stored.add(int(first))
    gaps = sorted(set(range(expected)) - stored)
    return [(c * step, min((c + 1) * step, rows)) for c in gaps]


def rows_per_file(array: zarr.Array) -> int:
    """Rows of ``array`` per stored file: a shard's, or a chunk's where it is not sharded."""
    return int(array.shards[0] if array.shards else array.chunks[0])


async def _listed(store, prefix: str) -> list[str]:
    return [key async for key in store.list_prefix(prefix)]


def chunk_gaps(
    arrays: dict[str, zarr.Array], rows: int, store: str, single_frame: bool = True
) -> list[str]:
    """One message per array whose committed rows miss chunks, naming the key and the rows.

    ``single_frame=False`` skips arrays of one frame per chunk (images): listing their
    chunks costs a file per frame (40 s for a 55,000-frame image store), so opening a store
    checks only the others and `ZarrStorage.verify` checks all.
    """
    problems = []
    for path, array in arrays.items():
        if rows_per_file(array) == 1 and not single_frame:
            continue
        gaps = missing_chunks(array, rows)
        if gaps:
            shown = ", ".join(f"[{a}, {b})" for a, b in gaps[:MAX_LISTED])
            problems.append(
                f"{store!r}: '{layout.DATA_GROUP}/{path}' is missing {len(gaps)} chunk"
                f"{'s' * (len(gaps) != 1)} of its committed rows: rows {shown}"
            )
    return problems


def undecodable_chunks(arrays: dict[str, zarr.Array], rows: int, reader) -> list[str]:
    """Decode every chunk of the first ``rows`` rows of every array (``reader``: the
    store's `ChunkedReader`); one message per chunk that fails, none when all decode."""
    problems = []
    for path, array in arrays.items():
        step = array.chunks[0]
        for start in range(0, rows, step):
            try:
                reader.decode(path, array, start, min(start + step, rows))
            except StoreError as error:
                problems.append(str(error))
    return problems
