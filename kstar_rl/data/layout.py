"""The on-disk layout of a demonstration store, shared by its reader and writer.

A store is a Zarr group laid out like Diffusion Policy's ``ReplayBuffer``::

    data/<key>                 time-major arrays, all episodes concatenated
                               (nested TensorDict keys are nested groups: data/rgb/front)
    meta/episode_ends          int64, exclusive end of each episode; written last (the commit)
    meta/episode_seed          int64, the env seed each episode was recorded from (-1: unknown)
    meta/keyframe_index        int64, global frame index of every keyframe, episode after episode
    meta/keyframe_ends         int64, exclusive end of each episode's run in keyframe_index

The root attributes hold ``kstar_rl``: the format version, the dataset attributes (robot,
task, instruction, control rate), the registered keys, ``chunks_complete`` (every chunk is
stored, so a missing one is damage; set by stores created since it existed) and, once
computed, per-key statistics. The root is created with them in one write. A store without them
but with ``data/`` and ``meta/episode_ends`` is read as a foreign Diffusion-Policy store.
"""

from __future__ import annotations

from kstar_rl.keys import EPISODE_SEED, KEYFRAME_ENDS

FORMAT_VERSION = 1
ATTRIBUTES_KEY = "kstar_rl"
REQUIRED_ATTRIBUTES = ("robot", "task", "control_rate")
OPTIONAL_ATTRIBUTES = ("instruction",)

DATA_GROUP = "data"
META_GROUP = "meta"
EPISODE_ENDS = "episode_ends"
KEYFRAME_INDEX = "keyframe_index"
META_ARRAYS = (EPISODE_SEED, KEYFRAME_INDEX, KEYFRAME_ENDS, EPISODE_ENDS)  # write order
UNCOMMITTED = -1  # fill value of the meta arrays: an entry resized but never written


class StoreError(ValueError):
    """A demonstration store that cannot be opened or written as asked."""


def key_to_path(key: str | tuple[str, ...]) -> str:
    """``("rgb", "front")`` -> ``"rgb/front"`` (the array's path under ``data/``)."""
    parts = (key,) if isinstance(key, str) else tuple(key)
    if not parts or any(not p or "/" in p for p in parts):
        raise StoreError(f"invalid data key {key!r}: expected non-empty names without '/'")
    return "/".join(parts)


def path_to_key(path: str) -> str | tuple[str, ...]:
    """``"rgb/front"`` -> ``("rgb", "front")``; a flat path stays a string."""
    parts = tuple(path.split("/"))
    return parts[0] if len(parts) == 1 else parts
