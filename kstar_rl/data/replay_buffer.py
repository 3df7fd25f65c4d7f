"""`keyframe_replay_buffer`: a demonstration store wired for keyframe training."""

from __future__ import annotations

import os

from torchrl.data import TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.envs.transforms import Compose, Transform

from kstar_rl.data.episode_writer import EpisodeWriter
from kstar_rl.data.windows import (
    COMMAND_LAG,
    KeyframeWindow,
    KeyframeWindowSampler,
)
from kstar_rl.data.zarr_storage import ZarrStorage, already_batched
from kstar_rl.keys import DENSE_OBSERVATION_KEYS


def keyframe_replay_buffer(
    storage: ZarrStorage | str | os.PathLike,
    batch_size: int = 64,
    history: int = 2,
    chunk: int = 2,
    *,
    cache: bool = True,
    observation_keys: tuple[str, ...] = DENSE_OBSERVATION_KEYS,
    transforms: list[Transform] | None = None,
    prefetch: int | None = None,
    shard: tuple[int, int] = (0, 1),
    action_source: str = "command",
    anchor_last: bool = False,
    start_weight: float = 1.0,
    held_out: tuple[int, ...] = (),
    only: tuple[int, ...] | None = None,
    image_history: bool = True,
    joint_target: str = "label",
) -> TensorDictReplayBuffer:
    """A replay buffer whose ``sample()`` is a batch of keyframe windows.

    Each sample has ``("observation", key)`` ``[B, history + 1, ...]``, ``action`` and
    ``target_joint_pos`` ``[B, chunk, ...]``, ``history_is_pad`` and ``action_is_pad``.
    ``transforms`` run after the window is shaped (normalisation, graph features ...).
    ``shard=(rank, world_size)`` samples only that rank's episodes (`KeyframeWindowSampler`).
    ``action_source``: ``"command"`` (the keyframes the expert sent) or ``"measured"`` (the TCP
    poses reached), see `kstar_rl.data.windows`. ``anchor_last``: the last keyframe of each
    episode is an anchor too, whose targets hold it (`KeyframeWindowSampler`). ``start_weight``:
    how much more often windows anchored at an episode's start are drawn. ``held_out``:
    episode indices never sampled; ``only``: sample just these (a validation split).
    ``image_history=False``: images of the anchor keyframe only (``[B, 1, ...]``), read at that
    frame alone (the storage's `ZarrStorage.image_column`): what the policy's vision encoder
    reads, at a seventh of the image reads of a window. ``joint_target``: ``"label"`` (joints
    whose FK is the action label: the store's ``joint_command`` with commanded labels) or
    ``"measured"`` (the joints reached), see `kstar_rl.data.windows`.
    """
    if not isinstance(storage, ZarrStorage):
        storage = ZarrStorage(storage, mode="r", cache=cache)
    wanted = None if image_history else history  # the anchor's column of the windows
    if storage.image_column not in (None, wanted):
        raise ValueError(
            f"{storage.store_path} already serves windows whose images are read at column "
            f"{storage.image_column} only; open the store again for windows with "
            f"image_history={image_history} and history={history}"
        )
    if wanted is not None:
        storage.image_column = wanted
    writer = ImmutableDatasetWriter() if storage.mode == "r" else EpisodeWriter()
    return TensorDictReplayBuffer(
        storage=storage,
        sampler=KeyframeWindowSampler(
            history,
            chunk,
            shard,
            COMMAND_LAG if action_source == "command" else None,
            anchor_last=anchor_last,
            start_weight=start_weight,
            held_out=held_out,
            only=only,
        ),
        writer=writer,
        transform=Compose(
            KeyframeWindow(
                history,
                chunk,
                observation_keys,
                action_source=action_source,
                image_history=image_history,
                joint_target=joint_target,
            ),
            *(transforms or []),
        ),
        batch_size=batch_size,
        prefetch=prefetch,
        collate_fn=already_batched,
    )
