"""`IKPostureInAction`: the env's action carries an IK posture after the keyframe.

KStar's joint head predicts the joint angles of the next keyframe. Seeding (and softly
pulling) the controller's IK with them makes execution pick the configuration the network
expects instead of whichever branch the solve from the current joints reaches (docs/method.md §4,
"beyond the paper"). A collector can only hand an env its action, so the posture travels in
it: ``[keyframe action, n_joints posture]``. A non-finite posture (a policy without a joint
head writes NaN) seeds from the current joints, as without the wrapper.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class IKPostureInAction(gym.ActionWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        keyframe = env.action_space
        self._keyframe_dim = keyframe.shape[0]
        low, high = env.unwrapped.robot.joint_limits.T
        self.action_space = gym.spaces.Box(
            np.concatenate([keyframe.low, low]).astype(np.float32),
            np.concatenate([keyframe.high, high]).astype(np.float32),
            dtype=np.float32,
        )

    def action(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} (keyframe "
                f"{self._keyframe_dim} + posture), got {action.shape}"
            )
        posture = action[self._keyframe_dim :].astype(np.float64)
        self.env.unwrapped.set_ik_posture(posture if np.isfinite(posture).all() else None)
        return action[: self._keyframe_dim]
