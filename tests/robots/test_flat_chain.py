"""`FlatChain` against pytorch-kinematics' whole-tree FK on the same chain: values and
gradients, both robots, both dtypes (the MuJoCo comparison is tests/robots/test_kinematics.py)."""

import numpy as np
import pytest
import torch

from kstar_rl.robots import Kinematics
from kstar_rl.robots.flat_chain import FlatChain


def configurations(robot, n, dtype, seed=0):
    lo, hi = robot.joint_limits.T
    q = np.random.default_rng(seed).uniform(lo - 0.3, hi + 0.3, size=(n, robot.n_joints))
    return torch.as_tensor(q, dtype=dtype)


def whole_tree(fk: Kinematics, q: torch.Tensor) -> torch.Tensor:
    """pytorch-kinematics' own pass over every frame, read at the joint and TCP frames."""
    chain = fk.chain
    names = chain.get_joint_parameter_names()
    index = torch.tensor([names.index(j) for j in fk.robot.joint_names])
    full = q.new_zeros(q.shape[0], len(names)).index_copy(1, index, q)
    frames = [chain.find_frame(f) for f in chain.get_frame_names(exclude_fixed=False)]
    frame_of_joint = {f.joint.name: f.name for f in frames}
    wanted = [frame_of_joint[j] for j in fk.robot.joint_names]
    wanted += [fk.robot.arms[a].tcp_frame for a in fk.robot.arm_names]
    return chain.forward_kinematics_tensor(full)[chain.get_frame_indices(*wanted)]


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_equals_pytorch_kinematics(robot, dtype):
    fk = Kinematics(robot, dtype)
    q = configurations(robot, 200, dtype)
    tolerance = 1e-12 if dtype == torch.float64 else 1e-6
    torch.testing.assert_close(fk.flat(q), whole_tree(fk, q), rtol=0, atol=tolerance)


def test_gradient_equals_pytorch_kinematics_analytical_one(robot):
    fk = Kinematics(robot, torch.float64)
    q = configurations(robot, 16, torch.float64, seed=3)
    weights = torch.randn(
        fk.flat(q).shape, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
    )
    grads = []
    for fn in (fk.flat, lambda angles: whole_tree(fk, angles)):
        angles = q.clone().requires_grad_()
        (fn(angles) * weights).sum().backward()
        grads.append(angles.grad)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-7, atol=1e-9)


def test_refuses_unknown_joints(robot):
    fk = Kinematics(robot)
    with pytest.raises(ValueError, match="no joints \\['elbow_of_a_third_arm'\\]"):
        FlatChain(fk.chain, ["elbow_of_a_third_arm"], [robot.arms[robot.arm_names[0]].tcp_frame])


def test_numpy_tables_survive_the_torch_tables_moving_to_shared_memory(robot):
    """A collector that shares the policy's tensors (MultiSyncCollector) moves their storage;
    NumPy views of it would then read freed memory (garbage joint indices, once seen as an
    IndexError in every multisync evaluation)."""
    fk = Kinematics(robot, torch.float64)
    tables = fk.flat._tables
    for name, array in tables["numpy"].items():
        if array is not None:
            assert not np.may_share_memory(array, tables["torch"][name].numpy()), name
    q = configurations(robot, 5, torch.float64)
    expected = fk.flat(q)
    for tensor in tables["torch"].values():
        if tensor is not None:
            tensor.share_memory_()
    torch.testing.assert_close(torch.as_tensor(fk.flat.numpy(q.numpy())), expected)
