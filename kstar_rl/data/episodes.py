"""Expert rollouts -> the frames a demonstration store holds."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import Episode
from kstar_rl.keys import ACTION, KEYFRAME_ENDS, TIME

FLOAT64_KEYS = (TIME,)  # kept in double precision; every other float is stored as float32


def episode_frames(episode: Episode) -> dict[str, np.ndarray]:
    """The dense frames of a recorded rollout (``env.record=True``) for `ZarrStorage`.

    Adds ``action``: at each frame, the keyframe action the expert sends next from there (the
    one being executed, or at a keyframe end the following one), so that ``action[t]`` is
    the action taken at observation ``t`` as in Diffusion Policy's stores.
    """
    if episode.trajectory is None:
        raise ValueError(f"episode {episode.seed} has no dense trajectory: record with record=True")
    if episode.keyframe_steps == 0:
        raise ValueError(f"episode {episode.seed} sent no action")
    trajectory = dict(episode.trajectory)
    ends = trajectory.pop(KEYFRAME_ENDS)
    frames = {
        key: value.astype(np.float32)
        if value.dtype.kind == "f" and key not in FLOAT64_KEYS
        else value
        for key, value in trajectory.items()
    }
    n_frames = len(frames[TIME])
    segment = np.searchsorted(ends, np.arange(n_frames), side="right")
    frames[ACTION] = episode.actions[np.minimum(segment, episode.keyframe_steps - 1)]
    return frames
