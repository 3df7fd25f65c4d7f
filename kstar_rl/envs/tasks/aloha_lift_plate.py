"""aloha_lift_plate — "Lift the plate." (ALOHA): a plate too wide for one gripper, lifted by both
arms together and held up for 3 s (the paper's real-robot task, in simulation).

The plate is a 0.36 x 0.20 m tray of 0.3 kg with a raised rim at each end (the ends the arms
face), the way a real plate is pinched at its rim. Real contact grasps. Success: for 3 s of
simulated time without a break, the plate's centre at least 10 cm above its resting height and
the plate within 15 degrees of level (one gripper alone tilts it past that).
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import Task, set_free_pose

BASE_HALF = np.array([0.18, 0.10, 0.004])
RIM_HALF = np.array([0.005, 0.06, 0.0175])
BASE_MASS = 0.2
RIM_MASS = 0.05
PLATE_FRICTION = (1.5, 0.01, 0.001)
LIFT = 0.10
MAX_TILT = np.deg2rad(15.0)
HOLD_TIME = 3.0
RIM_X = BASE_HALF[0] - RIM_HALF[0]  # rim centres at +-RIM_X (plate frame)


class AlohaLiftPlate(Task):
    name = "aloha_lift_plate"
    instruction = "Lift the plate."
    robot = "aloha"
    object_bodies = ("plate",)
    # between the arms (bases at x = -/+0.469, y = 0.5), within both grippers' reach
    origin_low = (-0.03, 0.44)
    origin_high = (0.03, 0.54)
    yaw_range = np.deg2rad(10.0)

    def build(self, spec, scene):
        plate = spec.worldbody.add_body(name="plate")
        plate.add_freejoint(name="plate_free")
        colour = [0.92, 0.92, 0.88, 1]
        plate.add_geom(
            name="plate_base",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=BASE_HALF,
            mass=BASE_MASS,
            rgba=colour,
            friction=PLATE_FRICTION,
        )
        for sign, name in ((-1, "plate_rim_left"), (1, "plate_rim_right")):
            plate.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=RIM_HALF,
                pos=[sign * RIM_X, 0, BASE_HALF[2] + RIM_HALF[2]],
                mass=RIM_MASS,
                rgba=colour,
                friction=PLATE_FRICTION,
            )

    def place(self, model, data, rng):
        set_free_pose(
            model, data, "plate", self.frame.to_world([0, 0, BASE_HALF[2]]), self.frame.quaternion()
        )
        self.rest_height = self.table_height + BASE_HALF[2]
        self._raised_since: float | None = None

    def success(self, model, data):
        plate = self._body_ids[0]
        up = data.xmat[plate].reshape(3, 3)[2, 2]  # the plate normal's z component
        raised = data.xpos[plate, 2] >= self.rest_height + LIFT and up >= np.cos(MAX_TILT)
        if not raised:
            self._raised_since = None
            return False
        if self._raised_since is None:
            self._raised_since = float(data.time)
        return data.time - self._raised_since >= HOLD_TIME - 1e-9
