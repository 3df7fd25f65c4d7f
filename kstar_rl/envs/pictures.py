"""Start and end frames of an expert episode as one picture (for docs and the demo)."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.cameras import CameraConfig, CameraRig
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.registration import make_gym_env
from kstar_rl.keys import RGB

VIEWS = ("front", "overhead")


def episode_picture(
    task: str, seed: int = 0, height: int = 240, width: int = 320, views=VIEWS
) -> tuple[np.ndarray, bool]:
    """``[2 * height, len(views) * width, 3]`` picture: the views at reset (top row) and after
    the expert's episode (bottom row), and whether the expert succeeded."""
    env = make_gym_env(task)
    rig = CameraRig(env.model, CameraConfig(tuple(views), height, width), env.model_cameras)
    try:
        env.reset(seed=seed)
        start = np.concatenate([rig.render(env.data)[RGB][v] for v in views], axis=1)
        episode = rollout(env, make_expert(env), seed)
        end = np.concatenate([rig.render(env.data)[RGB][v] for v in views], axis=1)
    finally:
        rig.close()
        env.close()
    return np.concatenate([start, end], axis=0), episode.success
