"""ZarrStorage: round trips, the TorchRL storage contract, atomic commits and clear errors."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
import torch
import zarr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from synthetic_data import ATTRIBUTES, evenly_spaced_keyframes, synthetic_episode
from torchrl.data import ReplayBuffer, SliceSampler, TensorDictReplayBuffer

from kstar_rl.data import (
    EpisodeWriter,
    StoreError,
    ZarrStorage,
    already_batched,
    layout,
    store_writing,
)

DTYPES = [np.float32, np.float64, np.int64, np.int32, np.uint8, np.bool_]


def _write(path, episodes, cache=False):
    storage = ZarrStorage(path, mode="a", attributes=ATTRIBUTES, cache=cache)
    for k, frames in enumerate(episodes):
        length = len(frames["time"])
        storage.append_episode(frames, keyframes=evenly_spaced_keyframes(length, 3), seed=k)
    return storage


def _flat(frames, prefix=""):
    out = {}
    for key, value in frames.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}/"))
        else:
            out[f"{prefix}{key}"] = value
    return out


@st.composite
def episodes_strategy(draw):
    n_keys = draw(st.integers(1, 4))
    specs = []
    for k in range(n_keys):
        dtype = draw(st.sampled_from(DTYPES))
        shape = tuple(draw(st.lists(st.integers(1, 3), max_size=3)))
        nested = draw(st.booleans())
        specs.append((f"g{k}/k{k}" if nested else f"k{k}", dtype, shape))
    lengths = draw(st.lists(st.integers(1, 40), min_size=1, max_size=4))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    episodes = []
    for length in lengths:
        frames = {"time": np.arange(length, dtype=np.float64)}
        for name, dtype, shape in specs:
            if dtype == np.bool_:
                value = rng.random((length, *shape)) > 0.5
            elif np.issubdtype(dtype, np.integer):
                info = np.iinfo(dtype)
                value = rng.integers(max(info.min, -1000), min(info.max, 1000), (length, *shape))
            else:
                value = rng.normal(size=(length, *shape)) * 100
            frames[name] = value.astype(dtype)
        episodes.append(frames)
    return episodes


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(episodes=episodes_strategy(), cache=st.booleans())
def test_round_trip_every_key_and_dtype(tmp_path_factory, episodes, cache):
    path = str(tmp_path_factory.mktemp("rt") / "s.zarr")
    _write(path, episodes)
    storage = ZarrStorage(path, cache=cache)
    expected = {k: np.concatenate([e[k] for e in episodes]) for k in episodes[0]}
    assert len(storage) == len(expected["time"])
    assert storage.n_episodes == len(episodes)
    everything = storage.get(slice(None))
    rows = np.random.default_rng(0).integers(0, len(storage), 17)
    some = storage.get(torch.as_tensor(rows))
    for path_key, value in expected.items():
        key = layout.path_to_key(path_key)
        got = everything.get(key).numpy()
        assert got.dtype == value.dtype, path_key
        np.testing.assert_array_equal(got, value, err_msg=path_key)
        np.testing.assert_array_equal(some.get(key).numpy(), value[rows], err_msg=path_key)


def test_index_kinds(store_path):
    rng = np.random.default_rng(1)
    episodes = [synthetic_episode(rng, 30), synthetic_episode(rng, 20)]
    storage = _write(store_path, episodes)
    joints = np.concatenate([e["joint_pos"] for e in episodes])
    assert storage.get(3).batch_size == torch.Size([])
    np.testing.assert_array_equal(storage.get(-1)["joint_pos"].numpy(), joints[-1])
    np.testing.assert_array_equal(storage.get([4, 1, 4])["joint_pos"].numpy(), joints[[4, 1, 4]])
    grid = storage.get(torch.tensor([[0, 49], [10, 10]]))
    assert grid.batch_size == torch.Size([2, 2])
    np.testing.assert_array_equal(
        grid["rgb", "front"][0, 1].numpy(), episodes[1]["rgb"]["front"][-1]
    )
    with pytest.raises(IndexError, match="row 50 is out of range"):
        storage.get(50)


def test_a_cached_store_holds_what_it_stored(store_path):
    """Depth maps are stored as float16: the in-memory copy of a cached store holds the
    stored values after an append or an in-place write, as a reopened store reads them."""
    rng = np.random.default_rng(5)
    episode = synthetic_episode(rng, 12)
    episode["depth"] = {"front": rng.random((12, 8, 8)).astype(np.float32) * 3}
    storage = _write(store_path, [episode], cache=True)
    rows = storage.get(slice(2, 4))
    rows["depth", "front"] = rows["depth", "front"] + 0.1
    storage.set(slice(2, 4), rows)
    cached = storage.get(slice(0, 12))["depth", "front"].numpy()
    reopened = ZarrStorage(store_path).get(slice(0, 12))["depth", "front"].numpy()
    np.testing.assert_array_equal(cached, reopened)
    assert cached.dtype == np.float32 and not np.array_equal(cached, episode["depth"]["front"])


def test_metadata_attributes_and_statistics(store_path):
    rng = np.random.default_rng(2)
    episodes = [synthetic_episode(rng, 25) for _ in range(3)]
    for episode in episodes:
        episode["depth"] = {"front": rng.random((25, 8, 8)).astype(np.float32)}
    storage = _write(store_path, episodes)
    np.testing.assert_array_equal(storage.episode_ends, [25, 50, 75])
    np.testing.assert_array_equal(storage.episode_seeds, [0, 1, 2])
    np.testing.assert_array_equal(storage.keyframes(1), evenly_spaced_keyframes(25, 3) + 25)
    mask = storage.episode_end_mask()
    assert mask.sum() == 3 and mask[24] and mask[74]
    stats = storage.statistics()
    joints = np.concatenate([e["joint_pos"] for e in episodes]).astype(np.float64)
    np.testing.assert_allclose(stats["joint_pos"]["min"], joints.min(0), rtol=1e-6)
    np.testing.assert_allclose(stats["joint_pos"]["std"], joints.std(0), rtol=1e-5)
    assert "rgb/front" not in stats and "depth/front" not in stats
    assert "joint_vel_sign" not in stats
    reopened = ZarrStorage(store_path)
    assert reopened.attributes["robot"] == "panda"
    assert reopened.attributes["format_version"] == layout.FORMAT_VERSION
    assert reopened._info["statistics"]["frames"] == 75  # stored, not recomputed
    # arrays: images 8 frames per chunk, low-dim keys in time blocks (Blosc zstd), depth
    # maps as float16 in blocks of about 64 KiB, images and maps with Blosc lz4hc, cameras'
    # arrays sharded (kstar_rl/data/encoding.py)
    root = zarr.open_group(store_path, mode="r")
    assert root["data/rgb/front"].chunks[0] == 8 and root["data/rgb/front"].shards is not None
    assert root["data/joint_pos"].shards is None
    depth = root["data/depth/front"]
    assert depth.dtype == np.float16 and reopened.get(0)["depth", "front"].dtype == torch.float32
    given = np.concatenate([e["depth"]["front"] for e in episodes])
    np.testing.assert_array_equal(
        reopened.get(slice(0, 75))["depth", "front"].numpy(),
        given.astype(np.float16).astype(np.float32),
    )
    assert depth.chunks[0] == max(1, (64 << 10) // (depth.shape[1] * depth.shape[2] * 2))
    assert root["data/joint_pos"].chunks[0] > 1000  # 4 float32 joints: 16384 rows
    assert root["data/joint_pos"].compressors[0].cname.value == "zstd"
    assert root["data/tcp_pose"].compressors[0].cname.value == "zstd"  # [2, 7]: not a map
    assert root["data/rgb/front"].compressors[0].cname.value == "lz4hc"
    assert depth.compressors[0].cname.value == "lz4hc"
    # chunk files straight in the array's folder: no folder per chunk coordinate
    chunk_files = list(Path(store_path, "data", "rgb", "front").iterdir())
    assert sorted(p.name for p in chunk_files if p.is_dir()) == []
    assert Path(store_path, "data", "rgb", "front", "c.0.0.0.0").is_file()


def test_replay_buffer_with_slice_sampler_reads_only_what_it_samples(store_path):
    rng = np.random.default_rng(3)
    _write(store_path, [synthetic_episode(rng, length) for length in (40, 25, 60)])
    storage = ZarrStorage(store_path)  # lazy
    read_sizes = []
    original_get = storage.get

    def counting_get(index):
        index = index[0] if isinstance(index, tuple) else index
        read_sizes.append(torch.as_tensor(index).numel())
        return original_get(index)

    storage.get = counting_get
    sampler = SliceSampler(
        slice_len=10,
        ends=storage.episode_end_mask(),
        cache_values=True,
        truncated_key=None,
        init_key=None,
    )
    rb = ReplayBuffer(storage=storage, sampler=sampler, batch_size=30, collate_fn=already_batched)
    batch = rb.sample()
    assert batch.shape == torch.Size([30])
    time = batch["time"].reshape(3, 10)
    np.testing.assert_allclose(torch.diff(time, dim=1).numpy(), 0.02, rtol=1e-6)  # one episode each
    assert read_sizes == [30]  # one read of the sampled rows, never the whole store


def test_replay_buffer_extend_appends_episodes(store_path):
    storage = ZarrStorage(store_path, mode="a", attributes=ATTRIBUTES)
    rb = TensorDictReplayBuffer(storage=storage, writer=EpisodeWriter(), collate_fn=already_batched)
    rng = np.random.default_rng(4)
    from kstar_rl.data.store_reading import _to_tensordict

    for length in (12, 9):
        frames = synthetic_episode(rng, length)
        td = _to_tensordict(_flat(frames), (length,))
        index = rb.extend(td)
        assert index[-1] == len(storage) - 1
    assert storage.n_episodes == 2 and len(rb) == 21
    # a reopened store's buffer appends at the end, it does not overwrite row 0
    again = ZarrStorage(store_path, mode="a")
    rb2 = TensorDictReplayBuffer(storage=again, writer=EpisodeWriter(), collate_fn=already_batched)
    rb2.extend(_to_tensordict(_flat(synthetic_episode(rng, 5)), (5,)))
    assert again.n_episodes == 3 and len(again) == 26


def test_in_place_overwrite_of_rows(store_path):
    rng = np.random.default_rng(5)
    storage = _write(store_path, [synthetic_episode(rng, 10)], cache=True)
    row = storage.get(slice(2, 4)).clone()
    row["joint_pos"] += 1.0
    storage.set(slice(2, 4), row)
    for reader in (storage, ZarrStorage(store_path)):
        np.testing.assert_allclose(
            reader.get(slice(2, 4))["joint_pos"].numpy(), row["joint_pos"].numpy()
        )
    with pytest.raises(
        StoreError,
        match=r"continue the store at 10 contiguously \(one whole episode\), got \[20, 21\]",
    ):
        storage.set([20, 21], row)
    with pytest.raises(StoreError, match=r"got \[10, 12, 13, 14, 15\]\.\.\.$"):
        storage.set(list(range(10, 21))[:1] + list(range(12, 20)), row)  # the first five named


def test_every_index_kind_reads_alike_at_its_bounds_in_both_read_modes(store_path, tmp_path):
    """Integer tensors at -n and n - 1 (refused past them), a reversed list of every row (not
    the whole store in order), a slice past the end (cut, as Python's), a whole-store
    rewrite by ``slice(None)``, and a one-frame store's row -1."""
    rng = np.random.default_rng(20)
    cached = _write(store_path, [synthetic_episode(rng, 7)], cache=True)
    lazy = ZarrStorage(store_path)
    expected = lazy.get(slice(None))["joint_pos"]
    backwards = list(range(7))[::-1]
    for reader in (cached, lazy):
        assert torch.equal(reader.get(torch.tensor([-7, 6]))["joint_pos"], expected[[0, 6]])
        for outside in (7, -8):
            with pytest.raises(IndexError, match="out of range"):
                reader.get(torch.tensor([0, outside]))
        assert torch.equal(reader.get(backwards)["joint_pos"], expected.flip(0))
        assert torch.equal(
            reader.get(np.array(backwards))["episode"], torch.zeros(7, dtype=torch.int64)
        )
        assert torch.equal(reader.get(slice(0, 12))["joint_pos"], expected)
        column = reader.get(np.arange(7).reshape(7, 1))  # every row in order, another shape
        assert column["joint_pos"].shape == (7, 1, 4) and column["episode"].shape == (7, 1)
    rewrite = cached.get(slice(None)).exclude("episode")
    rewrite["joint_pos"] += 1.0
    cached.set(slice(None), rewrite)
    assert torch.equal(ZarrStorage(store_path).get(slice(None))["joint_pos"], expected + 1.0)
    one = _write(str(tmp_path / "one.zarr"), [synthetic_episode(rng, 1)], cache=True)
    assert torch.equal(one.get(torch.tensor([-1]))["joint_pos"], one.get(0)["joint_pos"][None])


@pytest.mark.parametrize("cache", [False, True])
def test_an_in_place_write_of_scattered_and_repeated_rows_lands_row_for_row(store_path, cache):
    """Rows written in place by runs of consecutive rows: every run lands where it belongs,
    and a row given twice keeps its last value (NumPy's rule), on disk and in the in-memory
    copy alike."""
    rng = np.random.default_rng(12)
    storage = _write(store_path, [synthetic_episode(rng, 12)], cache=cache)
    expected = storage.get(slice(None))["joint_pos"].numpy().copy()
    rows = np.array([2, 9, 1, 2, 5, 7, 8, 2])
    values = storage.get(rows).exclude("episode")
    values["joint_pos"] = torch.arange(8, dtype=torch.float32)[:, None].expand(8, 4).clone()
    storage.set(rows, values)
    for row, value in zip(rows, range(8), strict=True):
        expected[row] = value  # the third write of row 2 wins
    assert expected[2, 0] == 7
    for reader in (storage, ZarrStorage(store_path)):
        np.testing.assert_array_equal(reader.get(slice(None))["joint_pos"].numpy(), expected)


def test_read_rows_and_the_end_mask_keep_their_dtypes(store_path):
    """Depth is stored as float16 and read back in the float32 it was appended in, by every
    read path; the end mask is boolean (``SliceSampler(ends=...)`` needs it so)."""
    rng = np.random.default_rng(13)
    storage = ZarrStorage(store_path, mode="w", attributes=ATTRIBUTES)
    depths = []
    for length in (6, 4):
        frames = synthetic_episode(rng, length)
        frames["depth"] = {"front": rng.random((length, 8, 8)).astype(np.float32)}
        depths.append(frames["depth"]["front"])
        storage.append_episode(frames, keyframes=[length - 1])
    stored = np.concatenate(depths).astype(np.float16).astype(np.float32)
    for reader in (storage, ZarrStorage(store_path), ZarrStorage(store_path, cache=True)):
        whole = reader.read_rows(("depth", "front"), 0, 10)
        assert whole.dtype == np.float32
        np.testing.assert_array_equal(whole, stored)
        got = reader.get(slice(None))["depth", "front"]
        assert got.dtype == torch.float32
        np.testing.assert_array_equal(got.numpy(), stored)
        mask = reader.episode_end_mask()
        assert mask.dtype == torch.bool and mask.nonzero().flatten().tolist() == [5, 9]


def test_stored_statistics_are_read_back_and_cover_appended_episodes(store_path):
    """Written statistics are reused while they cover the store (no data read), recomputed
    once an episode is appended; an empty store has none, a one-frame store has them."""
    rng = np.random.default_rng(14)
    storage = _write(store_path, [synthetic_episode(rng, 10)])
    written = storage.statistics()
    with mock.patch("kstar_rl.data.zarr_storage.array_statistics", side_effect=AssertionError):
        reused = ZarrStorage(store_path).statistics()  # from the attributes alone
    for key in written:
        for name in written[key]:
            assert torch.equal(reused[key][name], written[key][name]), (key, name)
    frames = synthetic_episode(rng, 5)
    frames["joint_pos"][:] = 50.0
    storage.append_episode(frames, keyframes=[4], seed=1)
    for reader in (storage, ZarrStorage(store_path)):
        assert torch.equal(reader.statistics()["joint_pos"]["max"], torch.full((4,), 50.0))
    empty = ZarrStorage(str(Path(store_path).with_name("empty.zarr")), mode="w",
                        attributes=ATTRIBUTES)  # fmt: skip
    with pytest.raises(StoreError, match=r"empty\.zarr' is empty: no statistics"):
        empty.statistics()
    empty.append_episode(synthetic_episode(rng, 1), keyframes=[0])
    one = empty.statistics()["joint_pos"]
    assert torch.equal(one["min"], one["max"])


def test_a_lazy_reader_holding_decoded_chunks_reads_an_in_place_write(store_path):
    rng = np.random.default_rng(6)
    storage = _write(store_path, [synthetic_episode(rng, 10)], cache=False)
    before = storage.get(slice(0, 10)).clone()  # decodes the chunks and keeps them
    assert storage._reader.cached_bytes > 0
    changed = before[2:4].clone()
    changed["joint_pos"] += 1.0
    storage.set(slice(2, 4), changed)
    after = storage.get(slice(0, 10))
    np.testing.assert_allclose(after["joint_pos"][2:4].numpy(), changed["joint_pos"].numpy())
    np.testing.assert_allclose(after["joint_pos"][4:].numpy(), before["joint_pos"][4:].numpy())


def test_statistics_follow_an_in_place_write(store_path):
    """Stored statistics cover the rows as written: an in-place write of the same number of
    rows makes them stale, so they are recomputed (before, the frame count alone decided)."""
    rng = np.random.default_rng(4)
    storage = _write(store_path, [synthetic_episode(rng, 10)])
    before = storage.statistics()["joint_pos"]["max"]
    rows = storage.get(slice(2, 4)).exclude("episode")
    rows["joint_pos"][:] = 100.0
    storage.set(slice(2, 4), rows)
    for reader in (storage, ZarrStorage(store_path)):
        after = reader.statistics()["joint_pos"]
        assert torch.equal(after["max"], torch.full_like(before, 100.0))
    written = zarr.open_group(store_path, mode="r").attrs[layout.ATTRIBUTES_KEY]["statistics"]
    assert written["keys"]["joint_pos"]["max"] == [100.0] * 4  # written back, recomputed


def test_statistics_never_outlive_the_rows_they_cover(store_path):
    """Emptied and refilled to the same length, or killed inside an in-place write after its
    rows landed: the stored statistics are gone, never reused for the new rows."""
    rng = np.random.default_rng(16)
    storage = _write(store_path, [synthetic_episode(rng, 10)])
    storage.statistics()
    TensorDictReplayBuffer(storage=storage, collate_fn=already_batched).empty()
    assert len(storage) == 0 and ZarrStorage(store_path).n_episodes == 0
    refill = synthetic_episode(rng, 10)
    refill["joint_pos"][:] = 77.0
    storage.append_episode(refill, keyframes=[9])
    for reader in (storage, ZarrStorage(store_path)):
        assert torch.equal(reader.statistics()["joint_pos"]["max"], torch.full((4,), 77.0))
    rows = storage.get(slice(2, 4)).exclude("episode")
    rows["joint_pos"][:] = 100.0
    real = store_writing._write_rows

    def lands_then_dies(array, *args):
        real(array, *args)
        if array.path == "data/joint_pos":
            raise KeyboardInterrupt

    with mock.patch.object(store_writing, "_write_rows", lands_then_dies):
        with pytest.raises(KeyboardInterrupt):
            storage.set(slice(2, 4), rows)
    reopened = ZarrStorage(store_path)
    assert reopened.get(2)["joint_pos"].max() == 100.0  # its rows landed
    assert torch.equal(reopened.statistics()["joint_pos"]["max"], torch.full((4,), 100.0))


def test_empty_deletes_every_episode_of_a_writable_store_only(store_path):
    """``ReplayBuffer.empty()``: every episode, keyframe and seed gone, on disk and in the
    in-memory copy; the store takes new episodes after; a read-only store refuses."""
    rng = np.random.default_rng(17)
    _write(store_path, [synthetic_episode(rng, n) for n in (6, 4)])
    with pytest.raises(StoreError, match=r"demos\.zarr' is open read-only"):
        TensorDictReplayBuffer(storage=ZarrStorage(store_path), collate_fn=already_batched).empty()
    for cache in (True, False):
        shutil.rmtree(store_path)
        _write(store_path, [synthetic_episode(rng, n) for n in (6, 4)])  # each mode from two
        storage = ZarrStorage(store_path, mode="a", cache=cache)
        assert len(storage) == 10
        TensorDictReplayBuffer(storage=storage, collate_fn=already_batched).empty()
        for reader in (storage, ZarrStorage(store_path)):
            assert (len(reader), reader.n_episodes, len(reader.keyframes())) == (0, 0, 0)
            assert reader.episode_seeds.tolist() == []
        assert storage.append_episode(synthetic_episode(rng, 3), keyframes=[2], seed=5) == 0
        assert storage[:]["joint_pos"].shape == (3, 4)  # the copy or the lazy read follows
        assert storage.keyframes(0).tolist() == [2] and storage.episode_seeds.tolist() == [5]
        assert storage.episode_ends.dtype == storage.keyframes().dtype == np.int64
        assert storage.episode_seeds.dtype == np.int64
        again = ZarrStorage(store_path)
        assert (len(again), again.episode_seeds.tolist(), again.keyframes().tolist()) == (
            3, [5], [2],
        )  # fmt: skip


def test_an_empty_killed_halfway_leaves_an_empty_store_that_takes_new_episodes(store_path):
    """``meta/episode_ends`` is the commit point of emptying too: it is cut first, so a kill
    while the other arrays shrink leaves a store that opens empty, never one whose episode
    ends point past its rows."""
    rng = np.random.default_rng(19)
    storage = _write(store_path, [synthetic_episode(rng, n) for n in (6, 4)])
    real, calls = zarr.Array.resize, []

    def first_then_dies(array, *args, **kwargs):
        calls.append(array.path)
        if len(calls) > 1:
            raise KeyboardInterrupt
        return real(array, *args, **kwargs)

    with mock.patch.object(zarr.Array, "resize", first_then_dies):
        with pytest.raises(KeyboardInterrupt):
            TensorDictReplayBuffer(storage=storage, collate_fn=already_batched).empty()
    assert calls[0] == "meta/episode_ends"
    reader = ZarrStorage(store_path)
    assert (len(reader), reader.n_episodes) == (0, 0)
    writer = ZarrStorage(store_path, mode="a")
    assert writer.append_episode(synthetic_episode(rng, 3), keyframes=[2], seed=4) == 0
    assert len(ZarrStorage(store_path)) == 3 and ZarrStorage(store_path).verify() == []


def test_frame_shapes_and_dtypes_are_as_appended(store_path):
    rng = np.random.default_rng(18)
    frames = synthetic_episode(rng, 5)
    frames["depth"] = {"front": rng.random((5, 8, 8)).astype(np.float32)}
    storage = ZarrStorage(store_path, mode="w", attributes=ATTRIBUTES)
    storage.append_episode(frames, keyframes=[4])
    reader = ZarrStorage(store_path)
    assert reader.frame_shape(("rgb", "front")) == (8, 8, 3)
    assert reader.frame_shape("tcp_pose") == (2, 7) and reader.frame_shape("time") == ()
    assert reader.frame_dtype(("depth", "front")) == np.float32  # stored as float16
    assert reader.frame_dtype("joint_vel_sign") == np.bool_
    assert reader.frame_dtype(("rgb", "front")) == np.uint8
    for lookup in (reader.frame_shape, reader.frame_dtype):
        with pytest.raises(KeyError, match=r"demos\.zarr' has no key \('rgb', 'side'\)"):
            lookup(("rgb", "side"))
    assert repr(reader) == (
        f"ZarrStorage({store_path!r}, mode='r', episodes=1, frames=5, cache=False)"
    )


def test_uncommitted_rows_are_ignored_and_dropped(store_path):
    rng = np.random.default_rng(6)
    episodes = [synthetic_episode(rng, 15), synthetic_episode(rng, 15)]
    _write(store_path, episodes)
    # simulate a crash mid-episode: data rows written, episode_ends not
    root = zarr.open_group(store_path, mode="a")
    for path in ("joint_pos", "time", "rgb/front"):
        array = root[f"data/{path}"]
        array.append(np.zeros((7, *array.shape[1:]), dtype=array.dtype))
    root["meta/episode_ends"].resize((3,))  # resized but never written: fill value -1
    reader = ZarrStorage(store_path)
    assert reader.n_episodes == 2 and len(reader) == 30
    writer = ZarrStorage(store_path, mode="a")
    writer.append_episode(synthetic_episode(rng, 4), keyframes=[3], seed=9)
    reopened = ZarrStorage(store_path, cache=True)
    assert reopened.n_episodes == 3 and len(reopened) == 34
    assert zarr.open_group(store_path)["data/joint_pos"].shape[0] == 34
    np.testing.assert_array_equal(
        reopened.get(slice(0, 15))["joint_pos"].numpy(), episodes[0]["joint_pos"]
    )


def test_clear_errors(store_path, tmp_path):
    rng = np.random.default_rng(7)
    with pytest.raises(StoreError, match="no demonstration store at"):
        ZarrStorage(str(tmp_path / "missing.zarr"))
    with pytest.raises(StoreError, match=r"needs the attributes \['control_rate'\]"):
        ZarrStorage(store_path, mode="a", attributes={"robot": "panda", "task": "x"})
    storage = _write(store_path, [synthetic_episode(rng, 10)])
    bad = synthetic_episode(rng, 10)
    bad["joint_pos"][4, 1] = np.nan
    with pytest.raises(StoreError, match="'joint_pos' is not finite \\(first at frame 4\\)"):
        storage.append_episode(bad, keyframes=[9])
    partial = synthetic_episode(rng, 10)
    del partial["gripper"]
    with pytest.raises(StoreError, match=r"missing \['gripper'\]"):
        storage.append_episode(partial, keyframes=[9])
    wrong = synthetic_episode(rng, 10, n_joints=5)
    with pytest.raises(
        StoreError, match="'joint_pos' is float32\\[5\\], the store holds float32\\[4\\]"
    ):
        storage.append_episode(wrong, keyframes=[9])
    with pytest.raises(StoreError, match="keyframes must increase"):
        storage.append_episode(synthetic_episode(rng, 10), keyframes=[5, 3])
    with pytest.raises(StoreError, match="read-only"):
        ZarrStorage(store_path).append_episode(synthetic_episode(rng, 10))
    assert ZarrStorage(store_path).n_episodes == 1  # nothing of the rejected episodes landed

    root = zarr.open_group(store_path, mode="a")
    info = dict(root.attrs[layout.ATTRIBUTES_KEY])
    root.attrs[layout.ATTRIBUTES_KEY] = {**info, "format_version": 99}
    with pytest.raises(StoreError, match="format version 99"):
        ZarrStorage(store_path)
    root.attrs[layout.ATTRIBUTES_KEY] = info
    del root["data/gripper"]
    with pytest.raises(
        StoreError, match="key 'gripper' is registered but 'data/gripper' is missing"
    ):
        ZarrStorage(store_path)
    del root["data/joint_pos"]
    root.create_array("data/joint_pos", shape=(5, 4), dtype="float32")
    info["keys"].pop("gripper")
    root.attrs[layout.ATTRIBUTES_KEY] = info
    with pytest.raises(
        StoreError, match="'data/joint_pos' has 5 rows but 'meta/episode_ends' ends at 10"
    ):
        ZarrStorage(store_path)


def test_reads_a_diffusion_policy_zarr2_store(tmp_path):
    """The field's format: zarr v2, data/<key>, meta/episode_ends, no attributes."""
    import numcodecs

    path = str(tmp_path / "pusht_like.zarr")
    root = zarr.open_group(path, mode="w", zarr_format=2)
    rng = np.random.default_rng(8)
    action = rng.normal(size=(30, 2)).astype(np.float32)
    image = rng.integers(0, 255, (30, 16, 16, 3), dtype=np.uint8)
    image[5] = 0  # equal to the fill value: not written (a store whose writer skipped it)
    data = root.require_group("data")
    data.create_array(
        "action",
        shape=action.shape,
        dtype="float32",
        chunks=(10, 2),
        compressors=numcodecs.Blosc("zstd"),
    )[:] = action
    img = data.create_array(
        "img", shape=image.shape, dtype="uint8", chunks=(1, 16, 16, 3), fill_value=0,
        config={"write_empty_chunks": False},
    )  # fmt: skip
    img[:] = image
    root.require_group("meta").create_array("episode_ends", data=np.array([12, 30]), chunks=(2,))
    storage = ZarrStorage(path)
    assert storage.foreign and storage.n_episodes == 2 and len(storage) == 30
    np.testing.assert_array_equal(storage.get(slice(None))["action"].numpy(), action)
    np.testing.assert_array_equal(storage.get([29])["img"].numpy(), image[[29]])
    assert not (Path(path) / "data" / "img" / img.metadata.encode_chunk_key((5, 0, 0, 0))).exists()
    assert storage.verify() == []  # an absent chunk of a foreign store is its fill value
    assert storage.get([5])["img"].sum() == 0
    assert storage.frame_dtype("action") == np.float32 and storage.frame_dtype("img") == np.uint8
    assert set(storage.statistics()) == {"action"}
    with pytest.raises(StoreError, match="foreign"):
        ZarrStorage(path, mode="a")
    with pytest.raises(
        StoreError,
        match=r"stores no keyframes \(a foreign store\): compute them with "
        r"kstar_rl\.data\.discover_keyframes",
    ):
        storage.keyframes()


def test_fsspec_url_state_dict_and_pickle(store_path):
    rng = np.random.default_rng(9)
    url = "memory://kstar-test/demos.zarr"
    storage = ZarrStorage(url, mode="w", attributes=ATTRIBUTES)
    storage.append_episode(synthetic_episode(rng, 8), keyframes=[7])
    assert ZarrStorage(url).n_episodes == 1
    local = _write(store_path, [synthetic_episode(rng, 8)])
    state = local.state_dict()
    assert state == {"store": store_path, "episodes": 1, "frames": 8}
    ZarrStorage(store_path).load_state_dict(state)
    with pytest.raises(StoreError, match="saw 2 episodes"):
        ZarrStorage(store_path).load_state_dict({**state, "episodes": 2})
    clone = pickle.loads(pickle.dumps(ZarrStorage(store_path, cache=True)))
    assert clone.mode == "r" and len(clone) == 8
    np.testing.assert_array_equal(
        clone.get(3)["joint_pos"].numpy(), local.get(3)["joint_pos"].numpy()
    )


def test_a_pickled_store_carries_no_data_and_contains_every_valid_row(store_path):
    """What a worker receives names the store; nothing decoded or cached travels with it."""
    rng = np.random.default_rng(3)
    _write(store_path, [synthetic_episode(rng, n) for n in (30, 40)])
    for cache in (True, False):
        storage = ZarrStorage(store_path, cache=cache)
        storage.get(slice(0, 70))  # the in-memory copy holds every frame; the lazy reader
        # has decoded chunks (the frames' images alone are 13 KiB)
        held = storage._cached.bytes() if cache else storage._reader.cached_bytes
        assert held > 4096
        assert len(pickle.dumps(storage)) < 4096
    assert storage.contains(-70) and not storage.contains(-71) and not storage.contains(70)
    rows = storage.contains(torch.tensor([-71, -70, 0, 69, 70]))
    assert rows.tolist() == [False, True, True, True, False]


def test_dumps_makes_its_folder_and_rewrites_a_dump(store_path, tmp_path):
    """A buffer dump into a new nested folder, then again into the same one (a checkpoint
    written every N steps)."""
    rng = np.random.default_rng(4)
    storage = _write(store_path, [synthetic_episode(rng, 8)])
    folder = tmp_path / "run" / "checkpoint" / "storage"
    storage.dumps(folder)
    storage.append_episode(synthetic_episode(rng, 6), keyframes=[5], seed=1)
    storage.dumps(folder)
    saved = json.loads((folder / "zarr_storage.json").read_text())
    assert saved == {"store": store_path, "episodes": 2, "frames": 14}


def test_a_state_dict_names_its_store_however_the_path_was_written(tmp_path, monkeypatch):
    """The same store by a relative and an absolute path is the same store; a state without
    a store, or of another URL, is refused by name."""
    rng = np.random.default_rng(15)
    monkeypatch.chdir(tmp_path)
    _write("demos.zarr", [synthetic_episode(rng, 8)])
    state = ZarrStorage("demos.zarr").state_dict()
    ZarrStorage(str(tmp_path / "demos.zarr")).load_state_dict(state)
    with pytest.raises(StoreError, match=r"state_dict is for store None, not 'demos\.zarr'"):
        ZarrStorage("demos.zarr").load_state_dict({"episodes": 1, "frames": 8})
    url = "memory://kstar-test/located.zarr"
    ZarrStorage(url, mode="w", attributes=ATTRIBUTES).append_episode(
        synthetic_episode(rng, 4), keyframes=[3]
    )
    ZarrStorage(url).load_state_dict(ZarrStorage(url).state_dict())
    with pytest.raises(StoreError, match=r"is for store 'memory://kstar-test/other\.zarr'"):
        ZarrStorage(url).load_state_dict({"store": "memory://kstar-test/other.zarr"})


def test_keyframes_are_recomputable_and_rewrites_survive_interruption(store_path):
    from kstar_rl.data import KeyframeRule, discover_keyframes

    rng = np.random.default_rng(10)
    episodes = [synthetic_episode(rng, 40) for _ in range(3)]
    for frames in episodes:  # slow joints so that the rule finds stops
        frames["joint_vel"] *= 0.05
    storage = _write(store_path, episodes)
    rule = KeyframeRule(velocity_threshold=0.08, rest_threshold=0.02, min_motion=0.5)
    expected = [
        discover_keyframes(e["joint_vel"], e["joint_pos"], e["gripper_command"], rule)
        for e in episodes
    ]
    storage.rewrite_keyframes(rule)
    reopened = ZarrStorage(store_path)
    for store in (storage, reopened):  # the writer itself and a reader opened after
        assert store.keyframe_rule == rule
        for k in range(3):
            np.testing.assert_array_equal(store.keyframes(k), expected[k] + 40 * k)
            assert store.keyframes(k).dtype == np.int64
    # a rewrite killed between its two writes leaves the marker: the store refuses to open
    writer = ZarrStorage(store_path, mode="a")  # opened before the patch: only the rewrite dies
    with mock.patch.object(zarr.Array, "resize", side_effect=KeyboardInterrupt):
        with pytest.raises(KeyboardInterrupt):
            writer.rewrite_keyframes(rule)
    with pytest.raises(StoreError, match="keyframe rewrite was interrupted"):
        ZarrStorage(store_path)
    ZarrStorage(store_path, mode="a")  # redoes it
    for k in range(3):
        np.testing.assert_array_equal(ZarrStorage(store_path).keyframes(k), expected[k] + 40 * k)
    # an interrupted rewrite: the marker is left in the attributes
    root = zarr.open_group(store_path, mode="a")
    info = dict(root.attrs[layout.ATTRIBUTES_KEY])
    root.attrs[layout.ATTRIBUTES_KEY] = {**info, "keyframe_rule": {**vars(rule), "rewriting": True}}
    root["meta/keyframe_index"].resize((3,))
    with pytest.raises(StoreError, match="keyframe rewrite was interrupted"):
        ZarrStorage(store_path)
    ZarrStorage(store_path, mode="a")  # redoes it
    repaired = ZarrStorage(store_path)
    np.testing.assert_array_equal(repaired.keyframes(1), expected[1] + 40)
    later = episodes[0]  # appended without keyframes: found by the store's own rule
    assert ZarrStorage(store_path, mode="a").append_episode(later) == 3
    np.testing.assert_array_equal(ZarrStorage(store_path).keyframes(3), expected[0] + 120)
    assert not np.array_equal(
        expected[0],
        discover_keyframes(later["joint_vel"], later["joint_pos"], later["gripper_command"]),
    )  # the default rule finds others


def test_keyframes_cannot_be_discovered_without_the_dense_data_the_rule_reads(store_path):
    rng = np.random.default_rng(11)
    frames = synthetic_episode(rng, 12)
    del frames["joint_vel"]
    storage = ZarrStorage(store_path, mode="w", attributes=ATTRIBUTES)
    storage.append_episode(frames, keyframes=[11])
    with pytest.raises(StoreError, match=r"demos\.zarr' lacks \['joint_vel'\] to discover"):
        storage.rewrite_keyframes()


def test_a_replay_buffer_dump_loads_into_its_own_store_and_refuses_another(tmp_path):
    """``ReplayBuffer.dumps`` records the store (the data stays in it); ``loads`` into a buffer
    over another store, or over a store with fewer episodes, is refused by name."""
    from kstar_rl.data import keyframe_replay_buffer

    stores = {}
    for name, episodes in (("a", 2), ("b", 1)):
        stores[name] = str(tmp_path / f"{name}.zarr")
        rng = np.random.default_rng(0)
        _write(stores[name], [synthetic_episode(rng, 12) for _ in range(episodes)])
    keys = ("joint_pos", "gripper", "tcp_pose")  # what the synthetic episodes record
    buffer = keyframe_replay_buffer(stores["a"], batch_size=4, observation_keys=keys)
    buffer.sample()
    buffer.dumps(tmp_path / "dump")
    saved = json.loads((tmp_path / "dump" / "storage" / "zarr_storage.json").read_text())
    assert saved == {"store": stores["a"], "episodes": 2, "frames": 24}
    keyframe_replay_buffer(stores["a"], observation_keys=keys).loads(
        tmp_path / "dump"
    )  # its own store
    with pytest.raises(StoreError, match=r"state_dict is for store .*a\.zarr.*, not .*b\.zarr"):
        keyframe_replay_buffer(stores["b"], observation_keys=keys).loads(tmp_path / "dump")
    shrunk = tmp_path / "shrunk"
    shutil.copytree(tmp_path / "dump", shrunk)
    saved["store"], saved["episodes"] = stores["b"], 2
    (shrunk / "storage" / "zarr_storage.json").write_text(json.dumps(saved))
    with pytest.raises(StoreError, match="the checkpoint saw 2 episodes"):
        keyframe_replay_buffer(stores["b"], observation_keys=keys).loads(shrunk)
    (tmp_path / "not_a_dump" / "storage").mkdir(parents=True)
    with pytest.raises(StoreError, match=r"zarr_storage\.json is missing: .*not_a_dump.storage"
                       " is not a dump of a ZarrStorage buffer"):  # fmt: skip
        keyframe_replay_buffer(stores["a"], observation_keys=keys).loads(tmp_path / "not_a_dump")


def test_the_default_slice_sampler_samples_within_episodes(tmp_path):
    """Each frame carries its episode index (TorchRL's default trajectory key), so a plain
    ``SliceSampler(num_slices=...)`` works on a store, cached or lazy, and no slice crosses
    an episode boundary."""
    path = str(tmp_path / "s.zarr")
    rng = np.random.default_rng(0)
    episodes = [synthetic_episode(rng, length) for length in (30, 12, 25)]
    for k, frames in enumerate(episodes):
        frames["time"] = np.full(len(frames["time"]), k, dtype=np.float64)  # the writer's index
    _write(path, episodes)
    for cached in (True, False):
        rb = TensorDictReplayBuffer(
            storage=ZarrStorage(path, cache=cached),
            sampler=SliceSampler(num_slices=4),
            batch_size=40,
            collate_fn=already_batched,
        )
        batch = rb.sample().reshape(4, 10)
        assert torch.equal(batch["episode"], batch["time"].to(torch.int64))
        assert (batch["episode"] == batch["episode"][:, :1]).all()  # within one episode
    storage = ZarrStorage(path, cache=True)
    assert storage[:]["episode"].tolist() == [0] * 30 + [1] * 12 + [2] * 25
    again = ZarrStorage(str(tmp_path / "t.zarr"), mode="w", attributes=ATTRIBUTES)
    again.append_episode(storage[30:42], keyframes=np.array([11]))  # a sample's column dropped
    assert "episode" not in again.keys


def test_lazy_and_in_memory_reads_agree_on_every_index_kind(store_path):
    """Both read modes give the same frames and episode indices for every index TorchRL's
    samplers pass, and refuse the same bad ones by value."""
    rng = np.random.default_rng(2)
    episodes = [synthetic_episode(rng, 7), synthetic_episode(rng, 5)]
    _write(store_path, episodes)
    lazy, memory = ZarrStorage(store_path), ZarrStorage(store_path, cache=True)
    joints = np.concatenate([e["joint_pos"] for e in episodes])
    mask = np.zeros(12, dtype=bool)
    mask[[1, 7, 11]] = True
    indices = {
        "int": 8, "negative int": -2, "list": [4, 1, 4], "slice": slice(2, 9, 3),
        "whole slice": slice(None), "range": range(10, 5, -2), "numpy": np.array([0, -1]),
        "tensor": torch.tensor([11, 0, 6]), "2-D tensor": torch.tensor([[0, 7], [-1, 3]]),
        "bool mask": mask, "bool tensor": torch.from_numpy(mask), "tuple of one": (slice(3, 5),),
        "uint": np.array([5, 6], dtype=np.uint8),
    }  # fmt: skip
    expected_episode = np.searchsorted([7, 12], np.arange(12), side="right")
    for name, index in indices.items():
        a, b = lazy.get(index), memory.get(index)
        rows = np.arange(12)[index[0] if isinstance(index, tuple) else index]
        assert a.batch_size == b.batch_size == torch.Size(rows.shape), name
        for frames in (a, b):
            np.testing.assert_array_equal(frames["joint_pos"].numpy(), joints[rows], err_msg=name)
            np.testing.assert_array_equal(frames["episode"].numpy(), expected_episode[rows])
        np.testing.assert_array_equal(a["rgb", "front"].numpy(), b["rgb", "front"].numpy())
    for storage in (lazy, memory):
        with pytest.raises(IndexError, match="row 12 is out of range for a store of 12 frames"):
            storage.get(12)
        with pytest.raises(IndexError, match="row -13 is out of range for a store of 12"):
            storage.get(-13)
        with pytest.raises(IndexError, match="-13"):
            storage.get(torch.tensor([0, -13]))
        with pytest.raises(
            IndexError, match=r"a boolean index must have shape \(12,\), got \(3,\)"
        ):
            storage.get(np.array([True, False, True]))
        for floats in (np.array([1.0]), torch.tensor([1.0]), torch.tensor([[1.0, 2.0]])):
            with pytest.raises(IndexError, match="storage index must be integers, got dtype float"):
                storage.get(floats)
        assert storage.contains(11) and storage.contains(-12) and not storage.contains(12)
        assert storage.contains(torch.tensor([0, 12, -13])).tolist() == [True, False, False]
        np.testing.assert_array_equal(storage.read_rows("joint_pos", 3, 9), joints[3:9])
        assert storage.read_rows("joint_pos", 4, 4).shape == (0, joints.shape[1])
        with pytest.raises(IndexError, match=r"rows \[5, 13\) are outside \[0, 12\)"):
            storage.read_rows("joint_pos", 5, 13)
        with pytest.raises(IndexError, match=r"rows \[6, 5\)"):
            storage.read_rows("joint_pos", 6, 5)
        with pytest.raises(KeyError, match="has no key 'nope'"):
            storage.read_rows("nope", 0, 1)


def test_windows_read_with_an_image_column_agree_in_memory_and_lazily(store_path):
    """With ``image_column`` a ``[B, W]`` index reads every low-dim frame and, at each column,
    the image of the row's anchor frame: the same in both read modes."""
    rng = np.random.default_rng(19)
    _write(store_path, [synthetic_episode(rng, 7), synthetic_episode(rng, 5)])
    index = torch.tensor([[0, 1, 2], [8, 9, 10]])
    full = ZarrStorage(store_path).get(index)
    for cache in (True, False):
        storage = ZarrStorage(store_path, cache=cache)
        storage.image_column = 1
        windows = storage.get(index)
        assert windows.batch_size == torch.Size([2, 3])
        assert torch.equal(windows["joint_pos"], full["joint_pos"])
        assert torch.equal(windows["episode"], torch.tensor([[0, 0, 0], [1, 1, 1]]))
        anchors = full["rgb", "front"][:, 1:2].expand(2, 3, 8, 8, 3)
        assert torch.equal(windows["rgb", "front"], anchors)
        storage.image_column = -2  # counted from the window's end, as Python indexes
        assert torch.equal(storage.get(index)["rgb", "front"], anchors)
        storage.image_column = -3
        first = full["rgb", "front"][:, :1].expand(2, 3, 8, 8, 3)
        assert torch.equal(storage.get(index)["rgb", "front"], first)
        for column in (3, -4):
            storage.image_column = column
            with pytest.raises(
                IndexError, match=f"image_column {column} is outside windows of 3 frames"
            ):
                storage.get(index)


def test_every_refused_write_names_what_it_refused_and_lands_nothing(store_path, tmp_path):
    rng = np.random.default_rng(8)
    storage = _write(store_path, [synthetic_episode(rng, 10)])
    within = r"keyframes must increase strictly within \[0, 10\), got "
    refused = {within + r"\[3, 10\]": [3, 10], within + r"\[-1, 3\]": [-1, 3], r"\[4, 4\]": [4, 4]}
    for message, keyframes in refused.items():
        with pytest.raises(StoreError, match=message):
            storage.append_episode(synthetic_episode(rng, 10), keyframes=keyframes)
    complex_values = synthetic_episode(rng, 10)
    complex_values["time"] = complex_values["time"].astype(np.complex64)
    with pytest.raises(StoreError, match="'time' has unsupported dtype complex64"):
        storage.append_episode(complex_values, keyframes=[9])
    no_discovery = synthetic_episode(rng, 10)
    del no_discovery["joint_vel"]
    fresh = ZarrStorage(str(tmp_path / "fresh.zarr"), mode="a", attributes=ATTRIBUTES)
    with pytest.raises(
        StoreError, match=r"lacks \['joint_vel'\] to discover them: pass keyframes="
    ):
        fresh.append_episode(no_discovery)
    ragged = synthetic_episode(rng, 10)
    ragged["time"] = ragged["time"][:7]
    with pytest.raises(StoreError, match="share a non-empty time axis, got lengths"):
        storage.append_episode(ragged, keyframes=[6])
    with pytest.raises(StoreError, match="an episode needs at least one key"):
        storage.append_episode({}, keyframes=[])
    with pytest.raises(StoreError, match="must be a TensorDict or a mapping, got <class 'list'>"):
        storage.append_episode([1, 2], keyframes=[])
    frames = storage.get(slice(0, 3)).exclude("episode")
    storage.statistics()  # stored: a refused in-place write must keep them
    with pytest.raises(StoreError, match=r"cannot write across the end of the store \(10 rows\)"):
        storage.set(slice(8, 11), frames)
    with pytest.raises(StoreError, match="data holds 3 rows, the cursor names 2"):
        storage.set(slice(4, 6), frames)
    with pytest.raises(
        StoreError, match=r"continue the store at 10 contiguously .*got \[11, 12, 13\]"
    ):
        storage.set(slice(11, 14), frames)
    assert ZarrStorage(store_path)._info["statistics"]  # no refused write dropped them
    with pytest.raises(
        StoreError, match=r"attributes \['format_version', 'keys', 'statistics'\] are managed"
    ):
        storage.set_attributes(format_version=99, keys={}, statistics={}, note="x")
    with pytest.raises(StoreError, match=r"mode must be one of \('r', 'a', 'w'\), got 'x'"):
        ZarrStorage(store_path, mode="x")
    assert ZarrStorage(store_path).n_episodes == 1 and len(ZarrStorage(store_path)) == 10
    assert "note" not in ZarrStorage(store_path).attributes  # the refused call set nothing
    storage.set(slice(10, 13), frames)  # rows that continue the store: one new episode
    again = ZarrStorage(store_path)
    assert again.n_episodes == 2 and again.episode_bounds(1) == (10, 13)
    np.testing.assert_array_equal(again.read_rows("joint_pos", 10, 13), frames["joint_pos"].numpy())
    with pytest.raises(IndexError, match="episode 2 out of range: the store has 2"):
        again.episode_bounds(2)
