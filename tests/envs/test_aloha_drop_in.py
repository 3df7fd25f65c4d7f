"""The env base takes the ALOHA robot unchanged: a task is only its objects and success rule.

A minimal task defined here (a block on the table) runs through the whole env: scene, cameras,
IK and keyframe control on the ViperX pair, and the TorchRL-facing spaces.
"""

import mujoco
import numpy as np
from gymnasium.utils.env_checker import check_env

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.scene import CAMERAS
from kstar_rl.envs.task import Task, add_free_body, set_free_pose


class BlockOnTable(Task):
    name = "test_aloha_block"
    instruction = "Look at the block."
    robot = "aloha"
    object_bodies = ("block",)
    origin_low = (-0.1, 0.45)
    origin_high = (0.1, 0.55)

    def build(self, spec, scene):
        add_free_body(spec, "block", mujoco.mjtGeom.mjGEOM_BOX, [0.02] * 3, 0.05, [0, 0, 1, 1])

    def place(self, model, data, rng):
        set_free_pose(model, data, "block", self.frame.to_world([0, 0, 0.02]), [1, 0, 0, 0])

    def success(self, model, data):
        return bool(data.xpos[self._body_ids[0], 2] > 0.3)


def test_aloha_env_runs_with_all_cameras():
    env = BimanualEnv(BlockOnTable(), cameras=CAMERAS, image_size=16)
    obs, info = env.reset(seed=0)
    assert obs["joint_pos"].shape == (12,) and obs["tcp_pose"].shape == (2, 7)
    assert abs(obs["object_state"][0, 2] - 0.02) < 0.005  # resting on the table top (z = 0)
    assert all(obs["rgb"][c].std() > 0 for c in CAMERAS)
    # a keyframe: the left TCP 5 cm up, the right one held
    action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]]).astype(float)
    action[2] += 0.05
    obs2, _, _, _, info = env.step(action)
    assert not info["ik_failure"].any()
    assert obs2["tcp_pose"][0, 2] - obs["tcp_pose"][0, 2] > 0.04
    np.testing.assert_allclose(obs2["tcp_pose"][1, :3], obs["tcp_pose"][1, :3], atol=0.01)
    env.close()


def test_aloha_env_passes_gymnasium_checker():
    env = BimanualEnv(BlockOnTable())
    check_env(env, skip_render_check=True)
    env.close()
