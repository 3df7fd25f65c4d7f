"""The lazy reader's chunk cache: rows equal Zarr's, each chunk decoded once while it is
cached, the least recently used evicted first within the byte budget, chunks too big to keep
(or a frame each) read through, and a cleared cache decoding afresh."""

from __future__ import annotations

import numpy as np
import pytest
import zarr

from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.chunk_decoder import SyncChunkDecoder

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
