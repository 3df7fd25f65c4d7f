"""Lazy row reads from Zarr arrays with a bounded cache of decoded chunks.

Zarr decodes whole chunks, and every read call costs about a millisecond of overhead, so
reading 64 scattered rows of a low-dimensional key row by row would decode the same chunk 64
times. `ChunkedReader` decodes each needed chunk once and keeps the most recently used ones
within a byte budget: low-dimensional keys (a few 1 MiB chunks) end up resident, while image
frames (one chunk each) are read on demand and evicted, so memory stays flat however large the
store. Chunks of local Zarr v3 arrays are decoded synchronously by `SyncChunkDecoder` (Zarr's
own codecs without its event loop); other stores keep Zarr's read path. A chunk that fails to
decode (damaged on disk, checksum mismatch) raises a `StoreError` naming the store, the key,
the chunk and its rows.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import zarr

from kstar_rl.data.chunk_decoder import SyncChunkDecoder
from kstar_rl.data.layout import DATA_GROUP, StoreError


class ChunkedReader:
    """Reads rows (axis 0) of several arrays, caching decoded chunks under one byte budget."""

    def __init__(self, max_bytes: int, source: str = ""):
        if max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self.source = source  # the store, for error messages
        self._chunks: OrderedDict[tuple[str, int], np.ndarray] = OrderedDict()
        self._bytes = 0
        self._decoders: dict[str, tuple[zarr.Array, SyncChunkDecoder | None]] = {}

    @property
    def cached_bytes(self) -> int:
        return self._bytes

    def clear(self) -> None:
        self._chunks.clear()
        self._bytes = 0
        self._decoders.clear()

    def _decoder(self, name: str, array: zarr.Array) -> SyncChunkDecoder | None:
        known = self._decoders.get(name)
        if known is None or known[0] is not array:
            known = self._decoders[name] = (array, SyncChunkDecoder.of(array))
        return known[1]

    def read(self, name: str, array: zarr.Array, rows: np.ndarray) -> np.ndarray:
        """``array[rows]`` for sorted, unique, in-range ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        step = array.chunks[0]
        chunk_bytes = step * int(np.prod(array.shape[1:], dtype=np.int64)) * array.dtype.itemsize
        if step == 1 or chunk_bytes * 4 > self.max_bytes:
            # one frame per chunk (images) or chunks too big to keep: read just these rows
            if not len(rows):
                return self._empty(array)
            decoder = self._decoder(name, array)
            if decoder is not None and step == 1:
                return self._decoded(name, array, rows, lambda: decoder.rows_of(rows))
            return self._decoded(name, array, rows, lambda: array.get_orthogonal_selection((rows,)))
        out = np.empty((len(rows), *array.shape[1:]), dtype=array.dtype)
        chunk_ids = rows // step
        # sorted rows: each chunk's rows are one run, copied by slices
        starts = np.flatnonzero(np.diff(chunk_ids, prepend=-1)).tolist()
        ends = [*starts[1:], len(rows)] if starts else []
        for begin, end in zip(starts, ends, strict=True):
            chunk = int(chunk_ids[begin])
            block = self._chunk(name, array, chunk, step)
            out[begin:end] = block[rows[begin:end] - chunk * step]
        return out

    def _chunk(self, name: str, array: zarr.Array, chunk: int, step: int) -> np.ndarray:
        key = (name, chunk)
        block = self._chunks.get(key)
        if block is not None:
            self._chunks.move_to_end(key)
            return block
        span = slice(chunk * step, min((chunk + 1) * step, array.shape[0]))
        decoder = self._decoder(name, array)
        read = (lambda: decoder.chunk(chunk)) if decoder is not None else (lambda: array[span])
        block = self._decoded(name, array, np.arange(span.start, span.stop), read)
        self._chunks[key] = block
        self._bytes += block.nbytes
        while self._bytes > self.max_bytes and len(self._chunks) > 1:
            _, evicted = self._chunks.popitem(last=False)
            self._bytes -= evicted.nbytes
        return block

    def decode(self, name: str, array: zarr.Array, start: int, stop: int) -> np.ndarray:
        """Rows [start, stop), uncached (the storage's in-memory mode, store verification)."""
        decoder = self._decoder(name, array)
        if decoder is None:
            return self._decoded(name, array, np.arange(start, stop), lambda: array[start:stop])
        step = decoder.step

        def read() -> np.ndarray:
            if stop <= start:
                return self._empty(array)
            first = start // step
            rows = np.concatenate(decoder.chunks(first, (stop - 1) // step))
            return rows[start - first * step : stop - first * step]

        return self._decoded(name, array, np.arange(start, stop), read)

    def _decoded(self, name: str, array: zarr.Array, rows: np.ndarray, read) -> np.ndarray:
        try:
            return read()
        except Exception as error:
            raise self._damage(name, array, rows, error) from error

    def _damage(self, name: str, array: zarr.Array, rows: np.ndarray, error: Exception):
        """The first chunk of ``rows`` that fails to decode on its own, as a `StoreError`."""
        step = array.chunks[0]
        where = f"{self.source!r}: '{DATA_GROUP}/{name}'"
        for chunk in np.unique(rows // step).tolist():
            span = (chunk * step, min((chunk + 1) * step, array.shape[0]))
            try:
                array[span[0] : span[1]]
            except Exception as cause:
                return StoreError(
                    f"{where} chunk {chunk} (rows [{span[0]}, {span[1]})) cannot be decoded: "
                    f"{type(cause).__name__}: {cause}"
                )
        return StoreError(
            f"{where} rows {int(rows.min())}..{int(rows.max())} could not be read: "
            f"{type(error).__name__}: {error}"
        )

    @staticmethod
    def _empty(array: zarr.Array) -> np.ndarray:
        return np.empty((0, *array.shape[1:]), dtype=array.dtype)
