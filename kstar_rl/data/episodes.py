"""Expert rollouts -> the frames a demonstration store holds."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import Episode
from kstar_rl.keys import ACTION, JOINT_COMMAND, JOINT_GOALS, KEYFRAME_ENDS, TIME

FLOAT64_KEYS = (TIME,)  # kept in double precision; every other float is stored as float32


def episode_frames(episode: Episode) -> dict[str, np.ndarray]:
    """The dense frames of a recorded rollout (``env.record=True``) for `ZarrStorage`.

    Adds ``action``: at each frame, the keyframe action the expert sends next from there (the
    one being executed, or at a keyframe end the following one), so that ``action[t]`` is
    the action taken at observation ``t`` as in Diffusion Policy's stores, and
    ``joint_command`` beside it: the joints the controller's IK solved for that action (FK of
    them is the action's pose wherever IK succeeded), the kinematic module's target.
    """
    if episode.trajectory is None:
        raise ValueError(f"episode {episode.seed} has no dense trajectory: record with record=True")
    if episode.keyframe_steps == 0:
        raise ValueError(f"episode {episode.seed} sent no action")
    trajectory = dict(episode.trajectory)
    ends = trajectory.pop(KEYFRAME_ENDS)
    goals = trajectory.pop(JOINT_GOALS, None)
    frames = {
        key: value.astype(np.float32)
        if value.dtype.kind == "f" and key not in FLOAT64_KEYS
        else value
        for key, value in trajectory.items()
    }
    n_frames = len(frames[TIME])
    segment = np.searchsorted(ends, np.arange(n_frames), side="right")
    step = np.minimum(segment, episode.keyframe_steps - 1)
    frames[ACTION] = episode.actions[step]
    if goals is not None:  # absent: an env that reports no IK solutions
        if len(goals) != episode.keyframe_steps:
            raise ValueError(
                f"episode {episode.seed} has {len(goals)} IK solutions for "
                f"{episode.keyframe_steps} keyframes"
            )
        frames[JOINT_COMMAND] = goals[step].astype(np.float32)
    return frames
