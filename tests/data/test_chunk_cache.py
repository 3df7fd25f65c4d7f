"""The lazy reader's chunk cache: rows equal Zarr's, each chunk decoded once while it is
cached, the least recently used evicted first within the byte budget, chunks too big to keep
(or a frame each) read through, and a cleared cache decoding afresh."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
import zarr.storage

from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.chunk_decoder import SyncChunkDecoder
from kstar_rl.data.layout import StoreError

ROWS, STEP, WIDTH = 30, 4, 5  # 8 chunks of 4 rows x 5 float32: 80 bytes each, the last 2 rows
CHUNK_BYTES = STEP * WIDTH * 4


@pytest.fixture
def array(tmp_path):
    root = zarr.open_group(str(tmp_path / "store.zarr"), mode="w")
    data = np.arange(ROWS * WIDTH, dtype=np.float32).reshape(ROWS, WIDTH)
    out = root.create_array("x", shape=data.shape, chunks=(STEP, WIDTH), dtype=data.dtype)
    out[:] = data
    return out


def counted(reader: ChunkedReader, array) -> list[int]:
    """Record each chunk the reader decodes (the decoder's own method, wrapped)."""
    decoder = reader._decoder("x", array)
    assert isinstance(decoder, SyncChunkDecoder)
    decoded, chunk = [], decoder.chunk

    def chunk_counted(index):
        decoded.append(index)
        return chunk(index)

    decoder.chunk = chunk_counted
    return decoded


def test_rows_equal_zarrs_across_chunks_and_the_last_short_one(array):
    reader = ChunkedReader(100 * CHUNK_BYTES)
    for rows in ([0], [3, 4], [0, 5, 6, 7, 8, 27, 28, 29], list(range(ROWS)), [29]):
        np.testing.assert_array_equal(reader.read("x", array, np.array(rows)), array[rows])
    empty = reader.read("x", array, np.array([], dtype=np.int64))
    assert empty.shape == (0, WIDTH) and empty.dtype == np.float32
    assert reader.cached_bytes == 7 * CHUNK_BYTES + 2 * WIDTH * 4  # every chunk, once


def test_each_chunk_is_decoded_once_while_cached(array):
    reader = ChunkedReader(100 * CHUNK_BYTES)
    decoded = counted(reader, array)
    reader.read("x", array, np.array([0, 1, 9]))
    reader.read("x", array, np.array([2, 3, 8, 10]))
    assert decoded == [0, 2]  # chunks 0 and 2, once each
    assert reader.cached_bytes == 2 * CHUNK_BYTES


def test_the_least_recently_used_chunk_goes_first_within_the_budget(array):
    reader = ChunkedReader(4 * CHUNK_BYTES)  # the smallest budget that caches: 4 chunks
    decoded = counted(reader, array)
    for chunk in (0, 1, 2, 3):
        reader.read("x", array, np.array([chunk * STEP]))
    reader.read("x", array, np.array([0]))  # chunk 0 used again: chunk 1 is now the oldest
    reader.read("x", array, np.array([4 * STEP]))  # a fifth chunk evicts chunk 1
    assert reader.cached_bytes == 4 * CHUNK_BYTES
    reader.read("x", array, np.array([0, 2 * STEP, 3 * STEP]))  # still cached
    assert decoded == [0, 1, 2, 3, 4]
    reader.read("x", array, np.array([STEP]))  # evicted: decoded again
    assert decoded == [0, 1, 2, 3, 4, 1]
    assert reader.cached_bytes <= reader.max_bytes


def test_chunks_too_big_to_keep_are_read_through(array):
    reader = ChunkedReader(4 * CHUNK_BYTES - 1)  # under four chunks: nothing is cached
    rows = np.array([1, 6, 29])
    np.testing.assert_array_equal(reader.read("x", array, rows), array[rows.tolist()])
    assert reader.cached_bytes == 0
    nothing = ChunkedReader(0)
    np.testing.assert_array_equal(nothing.read("x", array, rows), array[rows.tolist()])
    assert nothing.cached_bytes == 0


def test_a_cleared_cache_decodes_afresh_and_sees_rewritten_rows(array):
    reader = ChunkedReader(100 * CHUNK_BYTES)
    np.testing.assert_array_equal(reader.read("x", array, np.array([5])), array[[5]])
    array[5] = -1.0  # rewritten in place: the cached chunk is stale until cleared
    assert reader.read("x", array, np.array([5]))[0, 0] != -1.0
    reader.clear()
    assert reader.cached_bytes == 0
    np.testing.assert_array_equal(reader.read("x", array, np.array([5])), np.full((1, WIDTH), -1.0))


def test_uncached_spans_equal_zarrs(array):
    reader = ChunkedReader(100 * CHUNK_BYTES)
    for start, stop in ((0, 30), (3, 9), (4, 8), (29, 30), (7, 7), (9, 3)):
        np.testing.assert_array_equal(reader.decode("x", array, start, stop), array[start:stop])
    assert reader.cached_bytes == 0  # decode bypasses the cache


def test_a_negative_budget_is_refused_by_value():
    with pytest.raises(ValueError, match="max_bytes must be >= 0, got -1"):
        ChunkedReader(-1)


def _memory_array(rows=ROWS, step=STEP):
    """The same rows in a Zarr array without a synchronous decoder (an in-memory store, as
    object stores are): the reader keeps Zarr's own read path."""
    root = zarr.open_group(zarr.storage.MemoryStore(), mode="w")
    data = np.arange(rows * WIDTH, dtype=np.float32).reshape(rows, WIDTH)
    out = root.create_array("x", shape=data.shape, chunks=(step, WIDTH), dtype=data.dtype)
    out[:] = data
    assert SyncChunkDecoder.of(out) is None
    return out


def test_zarrs_own_path_reads_caches_and_decodes_alike():
    array = _memory_array()
    reader = ChunkedReader(100 * CHUNK_BYTES)
    rows = np.array([1, 5, 6, 29])
    np.testing.assert_array_equal(reader.read("x", array, rows), array[rows.tolist()])
    assert reader.cached_bytes == 2 * CHUNK_BYTES + 2 * WIDTH * 4  # chunks 0, 1 and the last
    for start, stop in ((0, 30), (5, 9), (6, 27), (9, 9)):
        np.testing.assert_array_equal(reader.decode("x", array, start, stop), array[start:stop])
    frames = _memory_array(rows=6, step=1)  # one frame a chunk, no decoder
    np.testing.assert_array_equal(reader.read("f", frames, np.array([0, 4])), frames[[0, 4]])


def test_frames_are_read_through_whatever_the_budget_and_spans_cut_mid_chunk(tmp_path):
    root = zarr.open_group(str(tmp_path / "frames.zarr"), mode="w")
    frames = root.create_array("f", shape=(6, 3, 2), chunks=(1, 3, 2), dtype=np.uint8)
    frames[:] = np.arange(36, dtype=np.uint8).reshape(6, 3, 2)
    reader = ChunkedReader(1 << 30)
    np.testing.assert_array_equal(reader.read("f", frames, np.array([1, 4])), frames[[1, 4]])
    assert reader.cached_bytes == 0  # a frame per chunk is never kept
    empty = reader.read("f", frames, np.array([], dtype=np.int64))
    assert empty.shape == (0, 3, 2) and empty.dtype == np.uint8
    pairs = root.create_array("p", shape=(9, 2), chunks=(2, 2), dtype=np.int64)
    pairs[:] = np.arange(18).reshape(9, 2)
    through = ChunkedReader(0)  # two rows a chunk, nothing kept: read through
    np.testing.assert_array_equal(through.read("p", pairs, np.array([0, 3, 8])), pairs[[0, 3, 8]])
    whole = root.create_array("w", shape=(32, 2), chunks=(4, 2), dtype=np.int64)  # 8 full chunks
    whole[:] = np.arange(64).reshape(32, 2)
    for start, stop in ((0, 32), (5, 9), (6, 27), (28, 32)):
        np.testing.assert_array_equal(through.decode("w", whole, start, stop), whole[start:stop])


def test_every_read_path_names_the_damaged_chunk_and_its_rows(array, tmp_path):
    path = Path(array.store.root) / "x" / array.metadata.encode_chunk_key((1, 0))
    path.write_bytes(b"not a chunk")  # chunk 1: rows [4, 8)
    damaged = r"^'': 'data/x' chunk 1 \(rows \[4, 8\)\) cannot be decoded: RuntimeError: Zstd"
    cached, through = ChunkedReader(100 * CHUNK_BYTES), ChunkedReader(0)
    for read in (
        lambda: cached.read("x", array, np.array([0, 5])),
        lambda: through.read("x", array, np.array([6])),
        lambda: cached.decode("x", array, 2, 10),
    ):
        with pytest.raises(StoreError, match=damaged):
            read()
    np.testing.assert_array_equal(cached.read("x", array, np.array([0, 9])), array[[0, 9]])

    def failing():
        raise RuntimeError("the store went away")

    reader = ChunkedReader(0, source="s.zarr")  # rows whose chunks decode alone: the read failed
    with pytest.raises(StoreError) as raised:
        reader._decoded("x", array, np.array([21, 29, 25]), failing)
    assert str(raised.value) == (
        "'s.zarr': 'data/x' rows 21..29 could not be read: RuntimeError: the store went away"
    )
