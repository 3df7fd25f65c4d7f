"""Demonstrations: a Zarr store as a TorchRL storage, keyframes, training windows, collection."""

from kstar_rl.data.episode_writer import EpisodeWriter
from kstar_rl.data.episodes import episode_frames
from kstar_rl.data.keyframes import KeyframeRule, discover_keyframes
from kstar_rl.data.layout import FORMAT_VERSION, StoreError
from kstar_rl.data.replay_buffer import keyframe_replay_buffer
from kstar_rl.data.windows import KeyframeWindow, KeyframeWindowSampler
from kstar_rl.data.zarr_storage import ZarrStorage, already_batched

__all__ = [
    "FORMAT_VERSION",
    "EpisodeWriter",
    "KeyframeRule",
    "KeyframeWindow",
    "KeyframeWindowSampler",
    "StoreError",
    "ZarrStorage",
    "already_batched",
    "discover_keyframes",
    "episode_frames",
    "keyframe_replay_buffer",
]
