"""pick_laptop — "Pick up the notebook.": slide a closed laptop off-centre, then lift its edge.

A closed laptop (base 0.347 x 0.253 x 0.015, 1.35 kg; lid 0.34 x 0.245 x 0.001, 0.083 kg, on a
hinge along the back edge) lies on a 12 kg holder block 0.4 x 0.3 x 0.1 with the front edges
flush. Centred, it leaves the block no edge to get fingers under: one arm first pushes it
sideways (non-prehensile) until an edge overhangs, the other grasps that edge (prehensile) and
lifts. Success: the laptop is held and lifted. Lifted: the lid's centre 1.2 cm or more above
its resting height (RLBench's threshold relative to the rest height), so a laptop tilted up off
the block counts, and the base's centre 1.2 cm above its own, so that a lid flicked open (5.7
degrees lift its centre by 1.2 cm) on a laptop still lying on the block does not. Held: every
finger of one hand touches the laptop. Without it a finger that bumps the front corner while
sliding under it lifts both centres by up to 2.1 cm for up to 0.9 s, and the laptop falls back
when the jaws close: 5 of the expert's first 40 episodes ended "successful" that way.

Randomisation: the task origin on the table and a yaw in ±10 degrees (RLBench: ±180). Turned
further, the front corner the left hand takes swings towards the left arm's base, where its
horizontal approach folds the arm into the table (measured: 3 failures in 30 at ±15 degrees).
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import Task, add_free_body, finger_masks, geom_mask, set_free_pose, touching
from kstar_rl.robots import make_robot

HOLDER_HALF = np.array([0.15, 0.20, 0.05])  # task x (depth) x y (width) x z
HOLDER_MASS = 12.0
BASE_HALF = np.array([0.1265, 0.1735, 0.0075])
BASE_MASS = 1.35
LID_HALF = np.array([0.1225, 0.17, 0.0005])
LID_MASS = 0.083
LAPTOP_FRICTION = (0.8, 0.005, 0.0001)
LIFT_THRESHOLD = 0.012
# front edges flush: the laptop's -x edge on the holder's -x edge (the robots are on -x)
LAPTOP_CENTRE_X = -HOLDER_HALF[0] + BASE_HALF[0]


class PickLaptop(Task):
    name = "pick_laptop"
    instruction = "Pick up the notebook."
    object_bodies = ("laptop", "laptop_lid", "holder")
    origin_low = (0.24, -0.04)
    origin_high = (0.32, 0.04)
    yaw_range = np.deg2rad(10.0)

    def build(self, spec, scene):
        add_free_body(
            spec,
            "holder",
            mujoco.mjtGeom.mjGEOM_BOX,
            HOLDER_HALF,
            HOLDER_MASS,
            [0.35, 0.35, 0.4, 1],
            condim=3,
        )
        laptop = spec.worldbody.add_body(name="laptop")
        laptop.add_freejoint(name="laptop_free")
        laptop.add_geom(
            name="laptop_base",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=BASE_HALF,
            mass=BASE_MASS,
            rgba=[0.2, 0.2, 0.22, 1],
            friction=LAPTOP_FRICTION,
            condim=4,
        )
        hinge_x = BASE_HALF[0]  # the back edge, away from the robots
        lid = laptop.add_body(name="laptop_lid", pos=[hinge_x, 0, BASE_HALF[2]])
        lid.add_joint(
            name="laptop_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            range=[0.0, 2.0],
            damping=0.05,
        )  # closed at 0, opens upward
        lid.add_geom(
            name="laptop_lid",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=LID_HALF,
            pos=[-LID_HALF[0], 0, LID_HALF[2]],
            mass=LID_MASS,
            rgba=[0.55, 0.55, 0.6, 1],
            friction=LAPTOP_FRICTION,
        )

    def bind(self, model):
        super().bind(model)
        self._lid_geom = model.geom("laptop_lid").id
        self._base_geom = model.geom("laptop_base").id
        self._hinge_qpos = model.jnt_qposadr[model.joint("laptop_hinge").id]
        self._laptop = geom_mask(model, [self._lid_geom, self._base_geom])
        robot = make_robot(self.robot)
        self._fingers = [finger_masks(model, robot, arm) for arm in robot.arm_names]

    def place(self, model, data, rng):
        f = self.frame
        set_free_pose(model, data, "holder", f.to_world([0, 0, HOLDER_HALF[2]]), f.quaternion())
        top = 2 * HOLDER_HALF[2]
        set_free_pose(
            model,
            data,
            "laptop",
            f.to_world([LAPTOP_CENTRE_X, 0, top + BASE_HALF[2]]),
            f.quaternion(),
        )
        data.qpos[self._hinge_qpos] = 0.0
        self.rest_height = self.table_height + top + 2 * BASE_HALF[2] + LID_HALF[2]
        self.base_rest_height = self.table_height + top + BASE_HALF[2]

    def success(self, model, data):
        return self.lifted(data) and self.held(data)

    def lifted(self, data) -> bool:
        """Both the lid's and the base's centres at least `LIFT_THRESHOLD` above their rest."""
        lid = data.geom_xpos[self._lid_geom, 2] >= self.rest_height + LIFT_THRESHOLD
        base = data.geom_xpos[self._base_geom, 2] >= self.base_rest_height + LIFT_THRESHOLD
        return bool(lid and base)

    def held(self, data) -> bool:
        """Every finger of one hand touches the laptop (base or lid)."""
        return any(all(touching(data, self._laptop, f) for f in hand) for hand in self._fingers)
