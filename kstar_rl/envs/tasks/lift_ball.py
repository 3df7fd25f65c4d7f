"""lift_ball — "Lift the ball.": squeeze a 30 cm, 1 kg ball between both arms and raise it.

The gripper cannot hold the ball: the arms press on it from -y and +y (task frame) and friction
carries it (non-prehensile). Success: ball centre at world z >= 0.95 (>= ~5 cm above rest).
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import Task, add_free_body, set_free_pose

BALL_RADIUS = 0.15
BALL_MASS = 1.0
BALL_FRICTION = (1.2, 0.01, 0.001)  # rubber on the hand's plastic
SUCCESS_HEIGHT_ABOVE_TABLE = 0.198  # 0.95 m world with RLBench's table at 0.752 m


class LiftBall(Task):
    name = "lift_ball"
    instruction = "Lift the ball."
    object_bodies = ("ball",)
    origin_low = (0.05, -0.08)
    origin_high = (0.25, 0.08)
    yaw_range = np.deg2rad(22.5)

    def build(self, spec, scene):
        add_free_body(
            spec,
            "ball",
            mujoco.mjtGeom.mjGEOM_SPHERE,
            [BALL_RADIUS, 0, 0],
            BALL_MASS,
            [0.2, 0.45, 0.85, 1],
            friction=BALL_FRICTION,
            condim=6,
        )

    def place(self, model, data, rng):
        set_free_pose(model, data, "ball", self.frame.to_world([0, 0, BALL_RADIUS]), [1, 0, 0, 0])

    def success(self, model, data):
        return bool(
            data.xpos[self._body_ids[0], 2] >= self.table_height + SUCCESS_HEIGHT_ABOVE_TABLE
        )
