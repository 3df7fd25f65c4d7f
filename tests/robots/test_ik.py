import numpy as np
import pytest
import torch

from kstar_rl.geometry import frame_from_axes, matrix_to_quaternion, pose_matrix, rotation_angle
from kstar_rl.robots import BimanualIK, IKConfig, Kinematics


@pytest.fixture(scope="module")
def solvers():
    return {}


def ik_for(robot, solvers):
    if robot.name not in solvers:
        solvers[robot.name] = BimanualIK(robot)
    return solvers[robot.name]


def fk_targets(robot, n, seed):
    lo, hi = robot.joint_limits.T
    q = np.random.default_rng(seed).uniform(lo, hi, size=(n, robot.n_joints))
    out = Kinematics(robot, torch.float64)(torch.as_tensor(q))
    pos, rot = out.tcp_positions.numpy(), out.tcp_rotations.numpy()
    return [
        {arm: (pos[i, k], matrix_to_quaternion(rot[i, k])) for k, arm in enumerate(robot.arm_names)}
        for i in range(n)
    ]


def test_500_reachable_targets_from_home(robot, solvers):
    ik = ik_for(robot, solvers)
    fk = Kinematics(robot, torch.float64)
    results = [ik.solve(t, robot.home) for t in fk_targets(robot, 500, seed=123)]
    success = np.array([r.all_success for r in results])
    assert success.mean() >= 0.99
    for result, target in zip(results, fk_targets(robot, 500, seed=123), strict=True):
        if not result.all_success:
            continue
        # independent check of the solution with pytorch-kinematics
        out = fk(torch.as_tensor(result.joints))
        lo, hi = robot.joint_limits.T
        assert np.all(result.joints >= lo - 1e-9) and np.all(result.joints <= hi + 1e-9)
        for k, arm in enumerate(robot.arm_names):
            goal = pose_matrix(*target[arm])
            assert np.linalg.norm(out.tcp_positions[k].numpy() - goal[:3, 3]) <= 1e-3 + 1e-9
            assert rotation_angle(out.tcp_rotations[k].numpy(), goal[:3, :3]) <= 1e-2 + 1e-9


def test_far_targets_fail_and_arm_stays(robot, solvers):
    ik = ik_for(robot, solvers)
    current = robot.home + 0.05
    targets = {
        arm: (np.array(robot.arms[arm].base_pose.position) + [2.0, 0.0, 0.0], [1, 0, 0, 0])
        for arm in robot.arm_names
    }
    result = ik.solve(targets, current)
    assert not result.success.any()
    assert np.all(result.position_error > 0.5)
    np.testing.assert_array_equal(result.joints, current)
    assert np.all(result.attempts == ik.config.restarts + 1)
    assert np.all(result.iterations <= (ik.config.restarts + 1) * ik.config.max_iterations)


def test_one_arm_target_leaves_other_arm(robot, solvers):
    ik = ik_for(robot, solvers)
    target = fk_targets(robot, 1, seed=7)[0]
    result = ik.solve({"left": target["left"], "right": None}, robot.home)
    assert result.success.all()
    right = robot.arm_slice("right")
    np.testing.assert_array_equal(result.joints[right], robot.home[right])
    assert np.isnan(result.position_error[1])


def test_unreachable_arm_does_not_spoil_the_other(robot, solvers):
    ik = ik_for(robot, solvers)
    target = fk_targets(robot, 1, seed=8)[0]
    far = (np.array(robot.arms["right"].base_pose.position) + [0, 0, 2.0], [1, 0, 0, 0])
    result = ik.solve({"left": target["left"], "right": far}, robot.home)
    assert result.success.tolist() == [True, False]


def test_seed_near_solution_converges_fast(robot, solvers):
    ik = ik_for(robot, solvers)
    lo, hi = robot.joint_limits.T
    q = np.clip(robot.home + 0.2, lo, hi)
    out = Kinematics(robot, torch.float64)(torch.as_tensor(q))
    targets = {
        arm: (out.tcp_positions[k].numpy(), matrix_to_quaternion(out.tcp_rotations[k].numpy()))
        for k, arm in enumerate(robot.arm_names)
    }
    result = ik.solve(targets, robot.home)
    assert result.all_success and np.all(result.attempts == 1)
    assert np.all(result.iterations <= 30)


def test_posture_pulls_redundant_panda(panda, solvers):
    """The Panda has 7 joints for a 6-D pose: a posture picks among the solutions."""
    ik = ik_for(panda, solvers)
    target = {"left": ([0.25, 0.3, 1.05], [0, 1, 0, 0]), "right": None}
    posture = panda.home.copy()
    posture[2] = 0.6  # ask for a turned elbow (joint 3)
    plain = ik.solve(target, panda.home)
    pulled = ik.solve(target, panda.home, posture=posture)
    assert plain.all_success and pulled.all_success
    assert abs(pulled.joints[2] - 0.6) < abs(plain.joints[2] - 0.6)


def test_a_posture_off_the_solutions_still_reaches_the_target(panda, solvers):
    """A predicted posture is only near a solution; its pull must not cost the tolerance."""
    ik = ik_for(panda, solvers)
    targets = fk_targets(panda, 10, seed=11)
    rng = np.random.default_rng(0)
    lo, hi = panda.joint_limits.T
    failed = []
    for k, target in enumerate(targets):
        posture = np.clip(panda.home + rng.normal(0.0, 0.5, panda.n_joints), lo, hi)
        result = ik.solve(target, panda.home, seed=posture, posture=posture)
        if not result.all_success:
            failed.append((k, result.position_error.round(4).tolist()))
    assert not failed, failed


def test_deterministic(panda):
    targets = fk_targets(panda, 20, seed=5)
    a = [BimanualIK(panda).solve(t, panda.home).joints for t in targets]
    b = [BimanualIK(panda).solve(t, panda.home).joints for t in targets]
    np.testing.assert_array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize(
    ("targets", "match"),
    [
        ({"left": ([np.nan, 0, 1], [1, 0, 0, 0])}, "left target position must be finite"),
        ({"left": ([0, 0], [1, 0, 0, 0])}, r"left target position must have shape \(3,\)"),
        ({"left": ([0, 0, 1], [0, 0, 0, 0])}, "non-zero quaternion"),
        ({"left": ([0, 0, 1], [1, 0, 0])}, r"quaternion must have shape \(4,\)"),
        ({"middle": ([0, 0, 1], [1, 0, 0, 0])}, "unknown arm"),
        ({"left": ([0, 0, 1],)}, "must be \\(position, quaternion\\)"),
    ],
)
def test_malformed_targets(panda, solvers, targets, match):
    with pytest.raises(ValueError, match=match):
        ik_for(panda, solvers).solve(targets, panda.home)


def test_malformed_joints(panda, solvers):
    ik = ik_for(panda, solvers)
    with pytest.raises(ValueError, match=r"current_joints must have shape \(14,\)"):
        ik.solve({}, np.zeros(13))
    bad = panda.home.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="current_joints must be finite"):
        ik.solve({}, bad)


def test_non_normalised_quaternion_is_normalised(panda, solvers):
    ik = ik_for(panda, solvers)
    target = fk_targets(panda, 1, seed=9)[0]
    scaled = {arm: (p, 3.0 * q) for arm, (p, q) in target.items()}
    a, b = ik.solve(target, panda.home), ik.solve(scaled, panda.home)
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-9)


def _viperx_pointing_down(aloha, x_axis_deg=0.0):
    """aloha_lift_plate's grasp: the left hand over the plate's rim, pointing down, jaws
    across the rim (world x), optionally turned about world x."""
    rotation = frame_from_axes(
        np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0]), *aloha.tcp_axes
    )
    a = np.deg2rad(x_axis_deg)
    turn = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return {"left": ([-0.195, 0.457, 0.146], matrix_to_quaternion(turn @ rotation)), "right": None}


def test_a_solution_that_slid_onto_a_limit_gives_way_to_a_nearer_one(aloha):
    """From home the QP turns the ViperX's forearm roll onto its +pi stop; the mid-range
    solution (roll 0, wrist flipped) is nearer home and wins. On the stop, a 2 degree turn of
    the target flips the wrist (a jump of several radians that drops what the hand holds)."""
    roll = aloha.arm_slice("left").start + 3
    lo, hi = aloha.joint_limits[roll]
    sliding = BimanualIK(aloha, IKConfig(limit_restarts=0)).solve(
        _viperx_pointing_down(aloha), aloha.home
    )
    assert sliding.success[0] and min(sliding.joints[roll] - lo, hi - sliding.joints[roll]) < 0.02
    ik = BimanualIK(aloha)
    first = ik.solve(_viperx_pointing_down(aloha), aloha.home)
    assert first.success[0]
    assert min(first.joints[roll] - lo, hi - first.joints[roll]) > 0.5
    home_distance = np.linalg.norm((first.joints - aloha.home)[aloha.arm_slice("left")])
    assert home_distance < np.linalg.norm((sliding.joints - aloha.home)[aloha.arm_slice("left")])
    for degrees in (-2.0, 2.0):
        turned = ik.solve(_viperx_pointing_down(aloha, degrees), first.joints)
        assert turned.success[0]
        assert np.abs(turned.joints - first.joints).max() < 0.1


def test_config_validation():
    with pytest.raises(ValueError, match="position_tolerance"):
        IKConfig(position_tolerance=0)
    with pytest.raises(ValueError, match="restarts"):
        IKConfig(restarts=-1)
    with pytest.raises(ValueError, match="limit_margin"):
        IKConfig(limit_margin=-0.1)
