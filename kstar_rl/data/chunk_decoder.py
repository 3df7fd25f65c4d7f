"""Synchronous decoding of whole chunks of a local Zarr v3 array, with Zarr's own codecs.

Zarr 3's read path is asynchronous: every chunk goes through its event loop and every
compressed chunk's decode hops to a worker thread (`asyncio.to_thread`), about 1 ms of fixed
cost per call and 0.2 ms per chunk on this machine's two cores. A lazy image batch reads one
frame per chunk for 32 anchors and several image keys, so that bookkeeping, not the bytes or
the decompression, was 90% of lazy sampling (docs/performance.md, "Lazy image reads").
`SyncChunkDecoder` reads a chunk's file and runs the array's codec chain through the codecs'
synchronous `_decode_sync` (Zarr's `SupportsSyncCodec` protocol): the same codecs in the same
order, the checksum verified as before, about 9x faster for a batch of frames.

The chain the library writes (kstar_rl/data/encoding.py: bytes in native order, Blosc, CRC-32C)
is decoded without Zarr's buffer wrappers: the checksum checked by the same CRC-32C library,
the bytes decompressed by the same Blosc (numcodecs), half the time of a frame's decode through
the codec objects (32 -> 15 us, docs/performance.md). Any other chain goes through the codecs.

Sharded arrays (the cameras' frames, kstar_rl/data/encoding.py) are read the same way inside
their shard files: `ShardedChunkDecoder` reads a shard's index (the offsets and sizes of its
inner chunks, checked by its CRC-32C) once per version of the file and then only the bytes of
the chunks it wants; a whole range is read one shard file at a time.

It applies only where that is the whole story: Zarr v3 metadata, a local store, a regular grid
chunked along axis 0 alone, and codecs that all decode synchronously (sharding: one level, its
index at the end). Anything else (remote stores, Zarr v2, other layouts) gets ``None`` from
`SyncChunkDecoder.of` and keeps Zarr's own path.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import google_crc32c
import numpy as np
import zarr
from numcodecs import blosc
from zarr.abc.codec import ArrayArrayCodec, ArrayBytesCodec, BytesBytesCodec, SupportsSyncCodec
from zarr.codecs import BloscCodec, BytesCodec, Crc32cCodec, Endian, ShardingCodec
from zarr.codecs.sharding import ShardingCodecIndexLocation
from zarr.core.buffer import default_buffer_prototype
from zarr.core.chunk_grids import RegularChunkGrid
from zarr.core.metadata.v3 import ArrayV3Metadata
from zarr.storage import LocalStore


class SyncChunkDecoder:
    """Decodes chunk ``i`` along axis 0 of one array: rows ``[i * step, (i + 1) * step)``."""

    def __init__(self, array: zarr.Array, codecs=None, chunk_shape=None):
        metadata = array.metadata
        codecs = metadata.codecs if codecs is None else codecs
        self.step = int(array.chunks[0])
        self.chunk_shape = tuple(int(n) for n in (chunk_shape or metadata.chunk_grid.chunk_shape))
        self._array = array  # its length is read per chunk: the store grows by appends
        self.dtype = array.dtype
        self.fill_value = metadata.fill_value
        self._folder = os.path.join(array.store.root, array.path)
        self._key = metadata.encode_chunk_key
        self._coords_tail = (0,) * (len(array.shape) - 1)
        self._prototype = default_buffer_prototype()
        spec = metadata.get_chunk_spec((0, *self._coords_tail), array.config, self._prototype)
        spec = dataclasses.replace(spec, shape=self.chunk_shape)
        # each codec with the spec of what it decodes to, outermost (bytes-to-bytes) first
        array_codecs = [c for c in codecs if isinstance(c, ArrayArrayCodec)]
        (bytes_codec,) = [c for c in codecs if isinstance(c, ArrayBytesCodec)]
        chain = []
        for codec in array_codecs:
            chain.append((codec, spec))
            spec = codec.resolve_metadata(spec)
        chain.append((bytes_codec, spec))
        spec = bytes_codec.resolve_metadata(spec)
        for codec in (c for c in codecs if isinstance(c, BytesBytesCodec)):
            chain.append((codec, spec))
            spec = codec.resolve_metadata(spec)
        self._chain = chain[::-1]
        self._blosc_with_checksum = _is_blosc_with_checksum(codecs)

    @classmethod
    def of(cls, array: zarr.Array) -> SyncChunkDecoder | None:
        """The decoder for ``array``, or None where Zarr's own read path must be kept."""
        metadata = array.metadata
        if not isinstance(metadata, ArrayV3Metadata) or not isinstance(array.store, LocalStore):
            return None
        if not isinstance(metadata.chunk_grid, RegularChunkGrid) or not array.shape:
            return None
        if tuple(metadata.chunk_grid.chunk_shape[1:]) != tuple(array.shape[1:]):
            return None
        codecs = metadata.codecs
        if len(codecs) == 1 and isinstance(codecs[0], ShardingCodec):
            return ShardedChunkDecoder.of_sharded(array)
        return cls(array) if _decodes_synchronously(codecs) else None

    def chunk(self, index: int) -> np.ndarray:
        """The decoded rows of chunk ``index`` (the last chunk cut to the array's end); an
        unwritten chunk reads as the fill value, as in Zarr. A damaged chunk raises the
        codec's error (e.g. the CRC-32C mismatch)."""
        rows = int(self._array.shape[0])
        stop = min(self.step, rows - index * self.step)
        if index < 0 or stop <= 0:
            raise IndexError(f"chunk {index} is outside an array of {rows} rows")
        data = self._chunk_bytes(index)
        if data is None:
            return np.full((stop, *self.chunk_shape[1:]), self.fill_value, dtype=self.dtype)
        block = self._decode(data)
        return block[:stop] if stop < self.step else block

    def chunks(self, first: int, last: int) -> list[np.ndarray]:
        """Chunks ``first`` ... ``last`` (inclusive), decoded."""
        return [self.chunk(c) for c in range(first, last + 1)]

    def _chunk_bytes(self, index: int) -> bytes | None:
        """The stored bytes of chunk ``index``; None where it was never written."""
        try:
            path = os.path.join(self._folder, self._key((index, *self._coords_tail)))
            with open(path, "rb") as file:
                return file.read()
        except FileNotFoundError:
            return None

    def _decode(self, data: bytes) -> np.ndarray:
        if self._blosc_with_checksum:
            block = self._blosc_chunk(data)
        else:
            decoded = self._prototype.buffer.from_bytes(data)
            for codec, spec in self._chain:
                decoded = codec._decode_sync(decoded, spec)
            block = decoded.as_numpy_array().reshape(self.chunk_shape)
        return block

    def _blosc_chunk(self, data: bytes) -> np.ndarray:
        """A chunk of the bytes -> Blosc -> CRC-32C chain: what Zarr's three codecs do, in
        one step (the stored checksum is the CRC-32C of the compressed bytes, little-endian,
        appended; a mismatch raises as Zarr's codec does)."""
        body = memoryview(data)[:-4]
        stored, computed = data[-4:], np.uint32(google_crc32c.value(body)).tobytes()
        if computed != stored:
            raise ValueError(
                f"Stored and computed checksum do not match. Stored: {stored!r}. "
                f"Computed: {computed!r}."
            )
        return np.frombuffer(blosc.decompress(body), dtype=self.dtype).reshape(self.chunk_shape)

    def rows_of(self, rows: np.ndarray) -> np.ndarray:
        """``array[rows]`` for sorted, unique, in-range ``rows`` of a one-row-chunk array."""
        out = np.empty((len(rows), *self.chunk_shape[1:]), dtype=self.dtype)
        for i, row in enumerate(rows.tolist()):
            out[i] = self.chunk(row)[0]
        return out


def _is_blosc_with_checksum(codecs) -> bool:
    """Whether ``codecs`` are exactly bytes (native byte order) -> Blosc -> CRC-32C."""
    if len(codecs) != 3:
        return False
    as_bytes, compressor, checksum = codecs
    return (
        isinstance(as_bytes, BytesCodec)
        and as_bytes.endian in (None, Endian(sys.byteorder))
        and isinstance(compressor, BloscCodec)
        and isinstance(checksum, Crc32cCodec)
    )


def _decodes_synchronously(codecs) -> bool:
    kinds = [isinstance(c, ArrayBytesCodec) for c in codecs]
    return all(isinstance(c, SupportsSyncCodec) for c in codecs) and sum(kinds) == 1


EMPTY = 2**64 - 1  # an unwritten inner chunk's offset and size in a shard index


class ShardedChunkDecoder(SyncChunkDecoder):
    """Chunk ``i`` along axis 0 of a sharded array, read from its shard file.

    A shard file holds ``per_shard`` inner chunks and, at its end, their (offset, size) pairs
    as little-endian uint64 followed by the CRC-32C of those pairs. The index is kept per shard
    with the file's identity (inode, size, modification time): a shard is rewritten whole
    (atomically, a new file) when an episode is appended to it, and then read afresh.
    """

    def __init__(self, array: zarr.Array, sharding: ShardingCodec):
        super().__init__(array, codecs=sharding.codecs, chunk_shape=sharding.chunk_shape)
        shard_rows = int(array.metadata.chunk_grid.chunk_shape[0])
        self.per_shard = shard_rows // self.step
        self._index_bytes = 16 * self.per_shard + 4
        self._indexes: dict[int, tuple[tuple[int, int, int], np.ndarray]] = {}

    @classmethod
    def of_sharded(cls, array: zarr.Array) -> ShardedChunkDecoder | None:
        (sharding,) = array.metadata.codecs
        shard_shape = tuple(int(n) for n in array.metadata.chunk_grid.chunk_shape)
        inner = tuple(int(n) for n in sharding.chunk_shape)
        if inner[1:] != shard_shape[1:] or shard_shape[0] % inner[0]:
            return None
        index = sharding.index_codecs
        if (
            sharding.index_location != ShardingCodecIndexLocation.end
            or len(index) != 2
            or not isinstance(index[0], BytesCodec)
            or index[0].endian not in (None, Endian.little)
            or not isinstance(index[1], Crc32cCodec)
            or not _decodes_synchronously(sharding.codecs)
        ):
            return None
        return cls(array, sharding)

    def _shard_path(self, shard: int) -> str:
        return os.path.join(self._folder, self._key((shard, *self._coords_tail)))

    def _index(self, shard: int, file) -> np.ndarray:
        """``[per_shard, 2]`` offsets and sizes of the open shard ``file``'s chunks."""
        status = os.fstat(file.fileno())
        identity = (status.st_ino, status.st_size, status.st_mtime_ns)
        known = self._indexes.get(shard)
        if known is not None and known[0] == identity:
            return known[1]
        file.seek(-self._index_bytes, os.SEEK_END)
        raw = file.read(self._index_bytes)
        index = _checked_index(raw, self.per_shard)
        self._indexes[shard] = (identity, index)
        return index

    def _chunk_bytes(self, index: int) -> bytes | None:
        shard, inner = divmod(index, self.per_shard)
        try:
            with open(self._shard_path(shard), "rb") as file:
                offset, size = self._index(shard, file)[inner].tolist()
                if offset == EMPTY:
                    return None
                file.seek(offset)
                return file.read(size)
        except FileNotFoundError:
            return None

    def chunks(self, first: int, last: int) -> list[np.ndarray]:
        """Each shard file read once, its chunks decoded from memory."""
        rows = int(self._array.shape[0])
        out = []
        for shard in range(first // self.per_shard, last // self.per_shard + 1):
            try:
                with open(self._shard_path(shard), "rb") as file:
                    data = file.read()
            except FileNotFoundError:
                data = None
            index = (
                None if data is None else _checked_index(data[-self._index_bytes :], self.per_shard)
            )
            lo = max(first, shard * self.per_shard)
            hi = min(last, (shard + 1) * self.per_shard - 1)
            for chunk in range(lo, hi + 1):
                stop = min(self.step, rows - chunk * self.step)
                offset, size = (
                    (EMPTY, 0) if index is None else index[chunk - shard * self.per_shard].tolist()
                )
                if offset == EMPTY:
                    block = np.full(
                        (stop, *self.chunk_shape[1:]), self.fill_value, dtype=self.dtype
                    )
                else:
                    block = self._decode(data[offset : offset + size])
                out.append(block[:stop] if stop < self.step else block)
        return out


def _checked_index(raw: bytes, per_shard: int) -> np.ndarray:
    """A shard index's bytes -> ``[per_shard, 2]`` uint64, its CRC-32C verified."""
    body, stored = raw[:-4], raw[-4:]
    if len(body) != 16 * per_shard or np.uint32(google_crc32c.value(body)).tobytes() != stored:
        raise ValueError("the shard index's stored and computed checksums do not match")
    return np.frombuffer(body, dtype="<u8").reshape(per_shard, 2)
