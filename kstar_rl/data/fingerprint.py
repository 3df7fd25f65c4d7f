"""`store_fingerprint`: a content hash of a demonstration store's committed episodes.

It covers what training reads apart from the camera frames: the episode bounds, seeds and
keyframes, and every non-camera array's committed rows, decoded (so the chunk layout and the
compressor do not change it), with each array's name, dtype and frame shape; the cameras
contribute their dtype and shape only (hashing 64 px frames of a 100-demonstration store would
cost seconds; the frames are renders of the states that are hashed). Two stores with the same
fingerprint hold the same trajectories, keyframes and labels.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

from kstar_rl.data import layout
from kstar_rl.data.encoding import is_camera_frame
from kstar_rl.data.zarr_storage import ZarrStorage

BLOCK_ROWS = 1 << 14


def store_fingerprint(store: str | os.PathLike | ZarrStorage) -> str:
    """The sha256 hex digest of ``store``'s committed content (see the module docstring)."""
    storage = store if isinstance(store, ZarrStorage) else ZarrStorage(store)
    digest = hashlib.sha256()
    for values in (storage.episode_ends, storage.episode_seeds, storage.keyframes()):
        digest.update(np.ascontiguousarray(values, dtype=np.int64).tobytes())
    for key in sorted(storage.keys, key=layout.key_to_path):
        path = layout.key_to_path(key)
        shape, dtype = storage.frame_shape(key), storage.frame_dtype(key)
        digest.update(f"{path}|{dtype}|{list(shape)}".encode())
        if is_camera_frame(path):
            continue
        for start in range(0, len(storage), BLOCK_ROWS):
            rows = storage.read_rows(key, start, min(start + BLOCK_ROWS, len(storage)))
            # float stores hash their bits: -0.0 and 0.0, or two NaNs, are told apart
            digest.update(np.ascontiguousarray(rows).tobytes())
    return digest.hexdigest()
