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

It applies only where that is the whole story: Zarr v3 metadata, a local store, a regular grid
chunked along axis 0 alone, and codecs that all decode synchronously (no sharding). Anything
else (remote stores, Zarr v2, other layouts) gets ``None`` from `SyncChunkDecoder.of` and keeps
Zarr's own path.
"""

from __future__ import annotations

import os
import sys

import google_crc32c
import numpy as np
import zarr
from numcodecs import blosc
from zarr.abc.codec import ArrayArrayCodec, ArrayBytesCodec, BytesBytesCodec, SupportsSyncCodec
from zarr.codecs import BloscCodec, BytesCodec, Crc32cCodec, Endian
from zarr.core.buffer import default_buffer_prototype
from zarr.core.chunk_grids import RegularChunkGrid
from zarr.core.metadata.v3 import ArrayV3Metadata
from zarr.storage import LocalStore


class SyncChunkDecoder:
    """Decodes chunk ``i`` along axis 0 of one array: rows ``[i * step, (i + 1) * step)``."""

    def __init__(self, array: zarr.Array):
        metadata = array.metadata
        self.step = int(array.chunks[0])
        self.chunk_shape = tuple(int(n) for n in metadata.chunk_grid.chunk_shape)
        self._array = array  # its length is read per chunk: the store grows by appends
        self.dtype = array.dtype
        self.fill_value = metadata.fill_value
        self._folder = os.path.join(array.store.root, array.path)
        self._key = metadata.encode_chunk_key
        self._coords_tail = (0,) * (len(array.shape) - 1)
        self._prototype = default_buffer_prototype()
        spec = metadata.get_chunk_spec((0, *self._coords_tail), array.config, self._prototype)
        # each codec with the spec of what it decodes to, outermost (bytes-to-bytes) first
        array_codecs = [c for c in metadata.codecs if isinstance(c, ArrayArrayCodec)]
        (bytes_codec,) = [c for c in metadata.codecs if isinstance(c, ArrayBytesCodec)]
        chain = []
        for codec in array_codecs:
            chain.append((codec, spec))
            spec = codec.resolve_metadata(spec)
        chain.append((bytes_codec, spec))
        spec = bytes_codec.resolve_metadata(spec)
        for codec in (c for c in metadata.codecs if isinstance(c, BytesBytesCodec)):
            chain.append((codec, spec))
            spec = codec.resolve_metadata(spec)
        self._chain = chain[::-1]
        self._blosc_with_checksum = _is_blosc_with_checksum(metadata.codecs)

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
        if not all(isinstance(c, SupportsSyncCodec) for c in metadata.codecs):
            return None
        kinds = [isinstance(c, ArrayBytesCodec) for c in metadata.codecs]
        return cls(array) if sum(kinds) == 1 else None

    def chunk(self, index: int) -> np.ndarray:
        """The decoded rows of chunk ``index`` (the last chunk cut to the array's end); an
        unwritten chunk reads as the fill value, as in Zarr. A damaged chunk raises the
        codec's error (e.g. the CRC-32C mismatch)."""
        rows = int(self._array.shape[0])
        stop = min(self.step, rows - index * self.step)
        if index < 0 or stop <= 0:
            raise IndexError(f"chunk {index} is outside an array of {rows} rows")
        try:
            path = os.path.join(self._folder, self._key((index, *self._coords_tail)))
            with open(path, "rb") as file:
                data = file.read()
        except FileNotFoundError:
            return np.full((stop, *self.chunk_shape[1:]), self.fill_value, dtype=self.dtype)
        if self._blosc_with_checksum:
            block = self._blosc_chunk(data)
        else:
            decoded = self._prototype.buffer.from_bytes(data)
            for codec, spec in self._chain:
                decoded = codec._decode_sync(decoded, spec)
            block = decoded.as_numpy_array().reshape(self.chunk_shape)
        return block[:stop] if stop < self.step else block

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
