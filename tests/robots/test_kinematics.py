import mujoco
import numpy as np
import pytest
import torch

from kstar_rl.geometry import rotation_angle
from kstar_rl.robots import Kinematics


def mujoco_kinematics(robot, q):
    """Joint anchors, TCP positions and rotations from MuJoCo's own mj_kinematics."""
    model = robot.model
    data = mujoco.MjData(model)
    joint_ids = [model.joint(j).id for j in robot.joint_names]
    qadr = model.jnt_qposadr[joint_ids]
    tcp = [model.body(robot.arms[a].tcp_frame).id for a in robot.arm_names]
    anchors, tcp_pos, tcp_rot = [], [], []
    for row in q:
        data.qpos[:] = model.qpos0
        data.qpos[qadr] = row
        mujoco.mj_kinematics(model, data)
        anchors.append(data.xanchor[joint_ids].copy())
        tcp_pos.append(data.xpos[tcp].copy())
        tcp_rot.append(data.xmat[tcp].reshape(2, 3, 3).copy())
    return np.array(anchors), np.array(tcp_pos), np.array(tcp_rot)


def random_configurations(robot, n, seed=0):
    lo, hi = robot.joint_limits.T
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, robot.n_joints))


def test_fk_matches_mujoco_on_1000_configurations(robot):
    q = random_configurations(robot, 1000)
    out = Kinematics(robot, torch.float64)(torch.as_tensor(q))
    anchors, tcp_pos, tcp_rot = mujoco_kinematics(robot, q)
    assert np.abs(out.joint_positions.numpy() - anchors).max() < 1e-5
    assert np.abs(out.tcp_positions.numpy() - tcp_pos).max() < 1e-5
    assert rotation_angle(out.tcp_rotations.numpy(), tcp_rot).max() < 1e-5


def test_float32_agrees_with_float64(robot):
    q = torch.as_tensor(random_configurations(robot, 64, seed=1))
    out64 = Kinematics(robot, torch.float64)(q)
    out32 = Kinematics(robot, torch.float32)(q.float())
    assert out32.joint_positions.dtype == torch.float32
    assert (out32.joint_positions.double() - out64.joint_positions).abs().max() < 1e-5
    assert (out32.tcp_rotations.double() - out64.tcp_rotations).abs().max() < 1e-5


def test_batch_shapes_and_quaternions(robot):
    fk = Kinematics(robot)
    q = torch.as_tensor(random_configurations(robot, 6), dtype=torch.float32).reshape(2, 3, -1)
    out = fk(q)
    n = robot.n_joints
    assert out.joint_positions.shape == (2, 3, n, 3)
    assert out.tcp_positions.shape == (2, 3, 2, 3)
    assert out.tcp_rotations.shape == (2, 3, 2, 3, 3)
    quat = out.tcp_quaternions()
    assert quat.shape == (2, 3, 2, 4)
    assert torch.allclose(quat.norm(dim=-1), torch.ones(()), atol=1e-5)
    assert (quat[..., 0] >= 0).all()
    single = fk(q[0, 0])
    assert single.joint_positions.shape == (n, 3)
    assert torch.allclose(single.tcp_positions, out.tcp_positions[0, 0])


def test_gradient_matches_finite_differences(robot):
    fk = Kinematics(robot, torch.float64)
    q = torch.as_tensor(random_configurations(robot, 2, seed=2)).requires_grad_()

    def scalar(angles):
        out = fk(angles)
        return out.joint_positions.sum(-1), out.tcp_positions, out.tcp_rotations

    assert torch.autograd.gradcheck(scalar, (q,), eps=1e-6, atol=1e-5)


def test_numpy_joint_positions_match_mujoco(robot):
    q = random_configurations(robot, 6, seed=2)
    positions = Kinematics(robot, torch.float64).joint_positions_numpy(q.reshape(2, 3, -1))
    assert isinstance(positions, np.ndarray) and positions.shape == (2, 3, robot.n_joints, 3)
    anchors, _, _ = mujoco_kinematics(robot, q)
    assert np.abs(positions.reshape(6, -1, 3) - anchors).max() < 1e-5


def test_rejects_wrong_joint_count(robot):
    with pytest.raises(ValueError, match=f"shape \\[..., {robot.n_joints}\\]"):
        Kinematics(robot)(torch.zeros(robot.n_joints + 1))
    with pytest.raises(ValueError, match="dtype"):
        Kinematics(robot, torch.float16)
