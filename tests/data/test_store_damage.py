"""Damaged stores are refused by name, never read as fewer, merged or zero-filled episodes."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import zarr
from synthetic_data import ATTRIBUTES, synthetic_episode

from kstar_rl.data.layout import StoreError
from kstar_rl.data.validation import missing_chunks
from kstar_rl.data.verify import main as verify_main
from kstar_rl.data.zarr_storage import ZarrStorage

LENGTHS = (10, 12, 9)


@pytest.fixture
def store(store_path):
    rng = np.random.default_rng(0)
    storage = ZarrStorage(store_path, mode="w", attributes=ATTRIBUTES)
    for length in LENGTHS:
        storage.append_episode(synthetic_episode(rng, length), keyframes=[length - 1])
    return store_path


def _chunk_file(store: str, key: str, *coords: int) -> Path:
    """The file of one chunk of ``data/<key>``, named as that array's metadata names it."""
    array = zarr.open_group(store, mode="r")[f"data/{key}"]
    return Path(store, "data", *key.split("/"), array.metadata.encode_chunk_key(coords))


def _set_ends(path: str, ends, dtype="int64") -> None:
    meta = zarr.open_group(path, mode="a")["meta"]
    del meta["episode_ends"]
    meta.create_array("episode_ends", data=np.asarray(ends, dtype=dtype), fill_value=-1)


@pytest.mark.parametrize(
    "ends, named",
    [
        ([10, 31, 22], "entry 2 is 22 after 31"),  # two ends swapped
        ([10, 10, 31], "entry 1 is 10 after 10"),  # a repeated end
        ([-3, 22, 31], "entry 0 is -3 after 0"),  # a negative first end
        ([-1, 22, 31], "entry 0 is -1 after 0"),  # the fill value, but not at the tail
    ],
)
def test_episode_ends_that_do_not_increase_strictly_are_refused(store, ends, named):
    _set_ends(store, ends)
    with pytest.raises(StoreError, match=f"'meta/episode_ends' must be positive.*{named}"):
        ZarrStorage(store)


def test_float_episode_ends_are_refused_and_unwritten_tail_entries_are_not_damage(store):
    _set_ends(store, [10.0, 22.0, 31.0], dtype="float64")
    with pytest.raises(StoreError, match="must hold integers, got dtype float64"):
        ZarrStorage(store)
    _set_ends(store, [10, 22, 31, -1, -1])  # resized by a crashed append, never written
    assert ZarrStorage(store).n_episodes == 3


def test_keyframes_outside_their_episode_are_refused(store):
    meta = zarr.open_group(store, mode="a")["meta"]
    meta["keyframe_index"][1] = 5  # episode 1 spans [10, 22)
    with pytest.raises(StoreError, match="entry 1 is frame 5, but episode 1 spans frames"):
        ZarrStorage(store)


def test_a_deleted_chunk_is_named_with_its_key_and_rows(store):
    _chunk_file(store, "joint_pos", 0, 0).unlink()
    with pytest.raises(
        StoreError,
        match=r"'data/joint_pos' is missing 1 chunk of its committed rows: rows \[0, 31\)",
    ):
        ZarrStorage(store)


def test_a_deleted_image_shard_is_found_on_opening(store):
    """Camera frames are sharded: a file holds many frames, so opening lists them cheaply."""
    _chunk_file(store, "rgb/front", 0, 0, 0, 0).unlink()
    message = f"{store!r}: 'data/rgb/front' is missing 1 chunk of its committed rows: rows [0, 31)"
    with pytest.raises(StoreError) as raised:
        ZarrStorage(store)
    assert str(raised.value) == message


def test_a_deleted_image_chunk_of_an_unsharded_store_is_found_by_verify(tmp_path):
    """Stores written before sharding (one file per frame) are listed by `verify` only:
    opening would list every frame."""
    store = str(tmp_path / "unsharded.zarr")
    unsharded = mock.patch("kstar_rl.data.store_writing.shard_rows", return_value=None)
    with unsharded, mock.patch("kstar_rl.data.encoding.IMAGE_CHUNK_FRAMES", 1):
        storage = ZarrStorage(store, mode="w", attributes=ATTRIBUTES)
        storage.append_episode(synthetic_episode(np.random.default_rng(0), 20), keyframes=[19])
    _chunk_file(store, "rgb/front", 15, 0, 0, 0).unlink()
    problems = ZarrStorage(store).verify()
    assert problems == [
        f"{store!r}: 'data/rgb/front' is missing 1 chunk of its committed rows: rows [15, 16)"
    ]


def test_a_corrupted_chunk_names_store_key_and_chunk_and_verify_exits_nonzero(store, capsys):
    assert verify_main([store]) == 0
    assert f"ok {store}: 3 episodes, 31 frames" in capsys.readouterr().out
    chunk = _chunk_file(store, "joint_pos", 0, 0)
    chunk.write_bytes(np.random.default_rng(1).bytes(chunk.stat().st_size))
    storage = ZarrStorage(store)  # lazy: opening reads no chunk of data
    with pytest.raises(StoreError, match=r"'data/joint_pos' chunk 0 \(rows \[0, 31\)\) cannot be"):
        storage.get(slice(0, 4))
    with pytest.raises(StoreError, match=r"'data/joint_pos' chunk 0"):
        ZarrStorage(store, cache=True)
    problems = storage.verify()
    assert len(problems) == 1 and "'data/joint_pos' chunk 0" in problems[0]
    command = [sys.executable, "-m", "kstar_rl.data.verify", store]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert f"DAMAGED {store}: 1 problem" in result.stdout and "joint_pos" in result.stdout


def test_creating_a_store_in_an_existing_folder_deletes_nothing_there(tmp_path):
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "keep.txt").write_text("mine")
    ZarrStorage(str(folder), mode="a", attributes=ATTRIBUTES)
    assert (folder / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize("separator", ["/", "."])
def test_missing_chunks_are_found_under_either_chunk_naming(tmp_path, separator):
    """Stores written before the flat naming (``c/<i>/<j>``) are checked as before."""
    root = zarr.open_group(tmp_path / "store.zarr", mode="w")
    array = root.create_array(
        "x",
        shape=(8, 3),
        chunks=(2, 3),
        dtype="float32",
        chunk_key_encoding={"name": "default", "separator": separator},
        config={"write_empty_chunks": True},
    )
    array[:] = 1.0
    assert missing_chunks(array, 8) == []
    Path(tmp_path, "store.zarr", "x", array.metadata.encode_chunk_key((1, 0))).unlink()
    assert missing_chunks(array, 8) == [(2, 4)]
    assert missing_chunks(array, 2) == []


def test_a_corrupted_chunk_met_by_the_statistics_pass_is_named(store):
    chunk = _chunk_file(store, "joint_pos", 0, 0)
    chunk.write_bytes(np.random.default_rng(2).bytes(chunk.stat().st_size))
    storage = ZarrStorage(store)
    storage._info.pop("statistics", None)  # as a store whose statistics were never written
    named = rf"^'{re.escape(store)}': array 'data/joint_pos' rows 0\.\.30 could not be read"
    with pytest.raises(StoreError, match=named):
        storage.statistics(write=False)
    with pytest.raises(StoreError, match=rf"^'{re.escape(store)}': 'data/joint_pos' chunk 0 "):
        storage.read_rows("joint_pos", 0, 5)  # the fingerprint's reads name it alike


def _shorten_meta(path: str, name: str, keep: int) -> None:
    meta = zarr.open_group(path, mode="a")["meta"]
    kept = meta[name][:keep]
    del meta[name]
    meta.create_array(name, data=kept, fill_value=-1)


@pytest.mark.parametrize(
    "name, keep, named",
    [
        ("episode_seed", 2, "'meta/episode_seed' has 2 entries but 3 episodes are committed"),
        ("keyframe_ends", 1, "'meta/keyframe_ends' has 1 entries but 3 episodes are committed"),
        ("keyframe_index", 2, "'meta/keyframe_index' has 2 entries but keyframe_ends needs 3"),
    ],
)
def test_meta_arrays_shorter_than_the_committed_episodes_are_refused_by_name(
    store, name, keep, named
):
    _shorten_meta(store, name, keep)
    with pytest.raises(StoreError, match=named):
        ZarrStorage(store)


def test_what_is_not_a_store_is_refused_as_such(store, tmp_path):
    meta = zarr.open_group(store, mode="a")["meta"]
    del meta["episode_ends"]
    damaged = r"is damaged: \['meta/episode_ends'\] missing, but its keys are registered"
    for mode in ("r", "a"):  # never read as empty, never completed into an empty store
        with pytest.raises(StoreError, match=damaged):
            ZarrStorage(store, mode=mode)
    root = zarr.open_group(store, mode="a")
    assert root["data/joint_pos"].shape[0] == sum(LENGTHS)  # the refusals wrote nothing
    del root["data"]  # a group and a meta array gone: both named
    with pytest.raises(StoreError, match=r"\['data', 'meta/episode_ends'\] missing"):
        ZarrStorage(store)
    del root["meta"]
    with pytest.raises(StoreError, match=r"\['data', 'meta'\] missing"):
        ZarrStorage(store, mode="a")
    empty = str(tmp_path / "empty.zarr")
    zarr.open_group(empty, mode="w")  # a Zarr group, neither ours nor Diffusion Policy's
    with pytest.raises(StoreError, match="is not a demonstration store: it has neither"):
        ZarrStorage(empty)
    with pytest.raises(StoreError, match="no demonstration store at"):
        ZarrStorage(str(tmp_path / "absent.zarr"))
    marked = ZarrStorage(empty, mode="a", attributes=ATTRIBUTES)  # writable: marked as ours
    assert marked.n_episodes == 0
    half_made = str(tmp_path / "half_made.zarr")  # creation cut before its groups were made
    zarr.open_group(half_made, mode="w").attrs.update(zarr.open_group(empty).attrs.asdict())
    for cache in (True, False):  # read as a store with no episode, of the right dtypes
        view = ZarrStorage(half_made, cache=cache)
        assert (len(view), view.n_episodes, view.keys) == (0, 0, [])
        assert view.keyframes().dtype == view.episode_seeds.dtype == np.int64
        assert view.keyframes().size == view.episode_seeds.size == 0
