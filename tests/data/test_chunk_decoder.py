"""The synchronous chunk decoder reads what Zarr reads, and steps aside where it cannot."""

from __future__ import annotations

import numpy as np
import pytest
import zarr
from zarr.codecs import BytesCodec, Crc32cCodec, ShardingCodec
from zarr.codecs.numcodecs import Zlib
from zarr.storage import MemoryStore

from kstar_rl.data.chunk_cache import ChunkedReader
from kstar_rl.data.chunk_decoder import ShardedChunkDecoder, SyncChunkDecoder
from kstar_rl.data.encoding import compressors
from kstar_rl.data.layout import StoreError


def _array(root, name, data, rows_per_chunk, rows_per_shard=None):
    array = root.create_array(
        name,
        shape=data.shape,
        chunks=(rows_per_chunk, *data.shape[1:]),
        shards=None if rows_per_shard is None else (rows_per_shard, *data.shape[1:]),
        dtype=data.dtype,
        compressors=compressors(name, data.dtype, data.shape[1:]),
    )
    array[:] = data
    return array


@pytest.fixture
def root(tmp_path):
    return zarr.open_group(str(tmp_path / "store.zarr"), mode="w")


@pytest.mark.parametrize("sharded", [False, True])
def test_decoded_rows_equal_zarr_for_frames_and_time_blocks(root, sharded):
    rng = np.random.default_rng(0)
    shards = (8, 8, 128) if sharded else (None, None, None)  # the last shard cut short
    frames = _array(root, "rgb", rng.integers(0, 255, (23, 6, 5, 3), dtype=np.uint8), 1, shards[0])
    depth = _array(root, "depth", rng.random((23, 6, 5)).astype(np.float32), 1, shards[1])
    joints = _array(root, "joints", rng.normal(size=(1000, 7)).astype(np.float32), 64, shards[2])
    for array in (frames, depth, joints):
        assert type(SyncChunkDecoder.of(array)).__name__ == (
            "ShardedChunkDecoder" if sharded else "SyncChunkDecoder"
        )
        decoder = SyncChunkDecoder.of(array)
        assert decoder is not None
        last = (array.shape[0] - 1) // decoder.step
        np.testing.assert_array_equal(decoder.chunk(last), array[last * decoder.step :])
        reader = ChunkedReader(1 << 20)
        rows = np.array([0, 3, 4, 17, 22])
        read, decoded = reader.read("a", array, rows), reader.decode("a", array, 2, 21)
        np.testing.assert_array_equal(read, array.oindex[rows])
        np.testing.assert_array_equal(decoded, array[2:21])
        assert read.dtype == decoded.dtype == array.dtype  # uint8 frames stay uint8
        np.testing.assert_array_equal(reader.decode("a", array, 5, 5), array[5:5])
    with pytest.raises(IndexError, match="chunk 23 is outside an array of 23 rows"):
        SyncChunkDecoder.of(frames).chunk(23)


def test_the_decoder_follows_appends_and_reads_unwritten_chunks_as_the_fill_value(root):
    array = root.create_array("x", shape=(4, 3), chunks=(2, 3), dtype=np.float32, fill_value=7.0)
    array[:2] = 1.0  # rows 2-3: never written, no chunk file
    decoder = SyncChunkDecoder.of(array)
    np.testing.assert_array_equal(decoder.chunk(1), array[2:4])
    array.append(np.full((3, 3), 2.0, dtype=np.float32))
    np.testing.assert_array_equal(decoder.chunk(3), array[6:7])


def test_a_rewritten_shard_is_read_afresh_and_unwritten_chunks_are_the_fill_value(root):
    """Appending into a shard rewrites its file: a decoder that read its index before reads
    the new one (the file's identity changed), never the old offsets."""
    array = root.create_array(
        "x", shape=(3, 2), chunks=(1, 2), shards=(4, 2), dtype=np.float32, fill_value=7.0
    )
    array[:2] = 1.0  # row 2 never written: an empty entry in the shard's index
    decoder = SyncChunkDecoder.of(array)
    np.testing.assert_array_equal(decoder.chunk(1), array[1:2])
    np.testing.assert_array_equal(decoder.chunk(2), np.full((1, 2), 7.0))
    array.append(np.arange(10, dtype=np.float32).reshape(5, 2))  # into shard 0, then shard 1
    for chunk in range(8):
        np.testing.assert_array_equal(decoder.chunk(chunk), array[chunk : chunk + 1])
    np.testing.assert_array_equal(np.concatenate(decoder.chunks(1, 7)), array[1:8])


def test_a_damaged_shard_is_a_store_error_naming_its_chunk(root):
    array = _array(root, "rgb", np.zeros((8, 6, 5, 3), dtype=np.uint8) + 9, 1, 4)
    path = root.store.root / "rgb" / array.metadata.encode_chunk_key((1, 0, 0, 0))
    data = bytearray(path.read_bytes())
    index = SyncChunkDecoder.of(array)._index(1, open(path, "rb"))
    offset, size = (int(v) for v in index[2])  # chunk 6's bytes
    data[offset + size // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    reader = ChunkedReader(1 << 20, source="store.zarr")
    np.testing.assert_array_equal(reader.read("rgb", array, np.array([0, 5])), array[[0, 5]])
    with pytest.raises(StoreError, match=r"'data/rgb' chunk 6 \(rows \[6, 7\)\) cannot be decoded"):
        reader.read("rgb", array, np.array([6]))
    data[-2] ^= 0xFF  # the index's checksum
    path.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="'data/rgb'"):
        ChunkedReader(1 << 20, source="store.zarr").decode("rgb", array, 0, 8)


def test_a_damaged_chunk_is_a_store_error_naming_it(root):
    array = _array(root, "rgb", np.zeros((4, 6, 5, 3), dtype=np.uint8) + 9, 1)
    path = root.store.root / "rgb" / array.metadata.encode_chunk_key((2, 0, 0, 0))
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    reader = ChunkedReader(1 << 20, source="store.zarr")
    np.testing.assert_array_equal(reader.read("rgb", array, np.array([0, 1])), array[:2])
    with pytest.raises(StoreError, match=r"'data/rgb' chunk 2 \(rows \[2, 3\)\) cannot be decoded"):
        reader.read("rgb", array, np.array([1, 2]))


def test_zarrs_own_path_is_kept_where_the_decoder_does_not_apply(tmp_path):
    memory = zarr.open_group(MemoryStore(), mode="w")
    assert SyncChunkDecoder.of(memory.create_array("m", shape=(4, 3), dtype=np.float32)) is None
    local = zarr.open_group(str(tmp_path / "s.zarr"), mode="w")
    split = local.create_array("split", shape=(4, 6), chunks=(2, 3), dtype=np.float32)
    assert SyncChunkDecoder.of(split) is None  # chunked across a frame
    sharded = local.create_array(
        "sharded", shape=(8, 3), dtype=np.float32,
        serializer=zarr.codecs.ShardingCodec(chunk_shape=(2, 3), index_location="start"),
    )  # fmt: skip
    assert SyncChunkDecoder.of(sharded) is None  # its index first: Zarr's path
    sharded[:] = np.arange(24, dtype=np.float32).reshape(8, 3)
    reader = ChunkedReader(1 << 20)
    rows = np.array([1, 6])
    np.testing.assert_array_equal(reader.read("s", sharded, rows), sharded.oindex[rows])


def test_the_librarys_chain_and_any_other_decode_alike(root):
    """The library's bytes -> Blosc -> CRC-32C chain is decoded in one step, another chain
    (Zarr's default zstd, no checksum; big-endian bytes; a transpose) through the codecs: all
    as Zarr."""
    data = np.random.default_rng(1).random((9, 4, 3)).astype(np.float32)
    ours = _array(root, "depth", data, 2)
    default = root.create_array("plain", shape=data.shape, chunks=(2, 4, 3), dtype=data.dtype)
    big = root.create_array(
        "big", shape=data.shape, chunks=(2, 4, 3), dtype=data.dtype,
        serializer=zarr.codecs.BytesCodec(endian="big"),
        compressors=compressors("depth", data.dtype, data.shape[1:]),
    )  # fmt: skip
    transposed = root.create_array(
        "transposed", shape=data.shape, chunks=(2, 4, 3), dtype=data.dtype,
        filters=[zarr.codecs.TransposeCodec(order=(0, 2, 1))],
    )  # fmt: skip  # an array-to-array codec: the chain's first step, in its own spec
    default[:], big[:], transposed[:] = data, data, data
    arrays = (ours, default, big, transposed)
    direct = [SyncChunkDecoder.of(a)._blosc_with_checksum for a in arrays]
    assert direct == [True, False, False, False]
    for array in arrays:
        decoder = SyncChunkDecoder.of(array)
        decoded = np.concatenate([decoder.chunk(c) for c in range(5)])
        np.testing.assert_array_equal(decoded, data)


def test_time_blocks_over_absent_shards_are_the_fill_value_in_the_arrays_dtype(root):
    """A block read spanning shards, one never written (no file): that shard's rows are the
    fill value, of the array's dtype, and the written ones are read as Zarr reads them."""
    array = root.create_array(
        "x", shape=(11, 3), chunks=(2, 3), shards=(4, 3), dtype=np.uint8, fill_value=7
    )
    array[:4] = 1
    array[8:] = np.arange(9, dtype=np.uint8).reshape(3, 3)  # rows 4-7: shard 1 has no file
    decoder = SyncChunkDecoder.of(array)
    assert type(decoder).__name__ == "ShardedChunkDecoder"
    blocks = decoder.chunks(1, 5)  # chunks 1-5: shard 0's second, shard 1's two, shard 2's
    assert [b.dtype for b in blocks] == [np.dtype(np.uint8)] * 5
    assert [len(b) for b in blocks] == [2, 2, 2, 2, 1]  # the last chunk cut at row 11
    np.testing.assert_array_equal(np.concatenate(blocks), array[2:11])
    decoded = ChunkedReader(1 << 20).decode("x", array, 3, 11)
    assert decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, array[3:11])


def test_a_shard_split_across_a_frame_is_left_to_zarr(root):
    split = root.create_array(
        "split", shape=(8, 6), chunks=(2, 3), shards=(4, 6), dtype=np.float32
    )  # inner chunks split each frame: the decoder reads whole frames only
    assert SyncChunkDecoder.of(split) is None


def test_a_shard_index_whose_entries_were_swapped_is_refused_not_read_swapped(root):
    """The decoder checks the index's checksum: offsets that point at the wrong chunk are
    damage, named by the reader (which re-reads the chunk through Zarr for its message)."""
    array = _array(root, "rgb", np.arange(4, dtype=np.uint8)[:, None, None, None] + 1, 1, 4)
    assert isinstance(SyncChunkDecoder.of(array), ShardedChunkDecoder)
    path = root.store.root / "rgb" / array.metadata.encode_chunk_key((0, 0, 0, 0))
    data = bytearray(path.read_bytes())
    start = len(data) - (16 * 4 + 4)  # the index: 4 (offset, size) pairs, then its CRC-32C
    data[start : start + 32] = data[start + 16 : start + 32] + data[start : start + 16]
    path.write_bytes(bytes(data))
    for read in (
        lambda reader: reader.decode("rgb", array, 0, 4),
        lambda reader: reader.read("rgb", array, np.array([0])),
    ):
        named = r"chunk 0 \(rows \[0, 1\)\) cannot be decoded"
        with pytest.raises(StoreError, match=named) as caught:
            read(ChunkedReader(1 << 20, source="store.zarr"))
        assert "the shard index's stored and computed checksums do not match" in str(
            caught.value.__cause__
        )


def _library_sharding(**changed):
    """The library's sharding of a camera array (kstar_rl/data/encoding.py), one part changed."""
    inner = compressors("rgb", np.dtype(np.uint8), (6, 5, 3))
    settings = dict(
        chunk_shape=(1, 6, 5, 3),
        codecs=[BytesCodec(), *inner],
        index_codecs=[BytesCodec(endian="little"), Crc32cCodec()],
        index_location="end",
    )
    return ShardingCodec(**{**settings, **changed})


@pytest.mark.parametrize(
    "changed",
    [
        {"index_location": "start"},
        {"index_codecs": [BytesCodec()]},  # no checksum
        {"index_codecs": [BytesCodec(endian="big"), Crc32cCodec()]},
        {"codecs": [BytesCodec(), Zlib()]},  # decodes asynchronously only
    ],
    ids=["index first", "index without checksum", "big-endian index", "async codec"],
)
def test_shards_the_decoder_does_not_read_are_left_to_zarr(root, changed):
    data = np.arange(8 * 6 * 5 * 3, dtype=np.uint8).reshape(8, 6, 5, 3)
    array = root.create_array(
        "rgb", shape=data.shape, chunks=(4, 6, 5, 3), dtype=data.dtype,
        serializer=_library_sharding(**changed), compressors=None,
    )  # fmt: skip
    array[:] = data
    assert SyncChunkDecoder.of(array) is None
    reader = ChunkedReader(1 << 20)
    np.testing.assert_array_equal(reader.read("rgb", array, np.array([1, 6])), data[[1, 6]])
    np.testing.assert_array_equal(reader.decode("rgb", array, 2, 7), data[2:7])
    baseline = root.create_array(
        "lib", shape=data.shape, chunks=(4, 6, 5, 3), dtype=data.dtype,
        serializer=_library_sharding(), compressors=None,
    )  # fmt: skip
    assert type(SyncChunkDecoder.of(baseline)).__name__ == "ShardedChunkDecoder"
