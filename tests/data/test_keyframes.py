"""Keyframe discovery: synthetic minimum-jerk demonstrations and real expert rollouts."""

from __future__ import annotations

import numpy as np
import pytest

from kstar_rl.data import KeyframeRule, discover_keyframes
from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout

DT = 0.02


def min_jerk_demo(segments, n_joints=3, settle=10):
    """Dense (vel, pos, gripper) of segments ``(joint target, seconds, gripper state)``.

    Returns the frames and the index of each segment's last frame (the commanded keyframe).
    """
    position = np.zeros(n_joints)
    gripper = np.ones(2)
    vel, pos, grip, ends = [np.zeros(n_joints)], [position.copy()], [gripper.copy()], []
    for target, seconds, state in segments:
        target = np.asarray(target, float)
        gripper = np.asarray(state, float)
        steps = round(seconds / DT)
        for k in range(1, steps + 1):
            s = k / steps
            pos.append(position + (target - position) * (10 * s**3 - 15 * s**4 + 6 * s**5))
            vel.append((target - position) * (30 * s**2 - 60 * s**3 + 30 * s**4) / seconds)
            grip.append(gripper.copy())
        for _ in range(settle):
            pos.append(target.copy())
            vel.append(np.zeros(n_joints))
            grip.append(gripper.copy())
        position = target
        ends.append(len(pos) - 1)
    return np.array(vel), np.array(pos), np.array(grip), ends


def test_one_keyframe_per_stop_and_per_gripper_action():
    segments = [
        ([0.8, -0.4, 0.3], 2.0, [1, 1]),  # reach
        ([0.8, -0.4, 0.3], 0.5, [0, 1]),  # close the left gripper in place
        ([0.2, 0.1, 0.6], 1.5, [0, 1]),  # carry
        ([0.2, 0.1, 0.6], 0.5, [1, 1]),  # release
    ]
    vel, pos, grip, commanded = min_jerk_demo(segments)
    keyframes = discover_keyframes(vel, pos, grip)
    assert len(keyframes) == len(commanded)
    offsets = keyframes - np.array(commanded)
    assert keyframes[-1] == len(vel) - 1
    # at rest just before moving on (one frame early before a gripper change: its i+1 window)
    assert np.all((offsets >= -1) & (offsets <= 2)), offsets


def test_literal_rule_would_fire_repeatedly_but_runs_give_one_keyframe():
    vel, pos, grip, _ = min_jerk_demo([([1.0, 0.0, 0.0], 3.0, [1, 1])], settle=40)
    slow = np.abs(vel).max(axis=1) <= KeyframeRule().velocity_threshold
    assert slow.sum() > 20  # many "stopped" frames: the literal PerAct2 rule fires every 4
    assert discover_keyframes(vel, pos, grip).tolist() == [len(vel) - 1]


def test_transient_stop_and_tiny_motions_are_not_keyframes():
    vel, pos, grip, _ = min_jerk_demo(
        [
            ([1.0, 0.0, 0.0], 2.0, [1, 1]),
            ([1.0, 0.0, 0.005], 0.5, [1, 1]),
            ([0.0, 1.0, 0.0], 2.0, [1, 1]),
        ]
    )
    keyframes = discover_keyframes(vel, pos, grip)
    # the 5 mrad nudge does not count: reach, then the final pose
    assert len(keyframes) == 2


def test_edge_cases_and_bad_input():
    assert discover_keyframes(np.zeros((1, 3)), np.zeros((1, 3)), np.ones((1, 2))).size == 0
    still = discover_keyframes(np.zeros((30, 3)), np.zeros((30, 3)), np.ones((30, 2)))
    assert still.tolist() == [29]
    with pytest.raises(ValueError, match="share a non-empty time axis"):
        discover_keyframes(np.zeros((5, 3)), np.zeros((4, 3)), np.ones((5, 2)))


@pytest.mark.parametrize("task", ["lift_ball", "aloha_handover_item_easy"])
def test_expert_keyframes_are_recovered(task):
    """Every keyframe the expert commanded is found again, within a few frames."""
    env = BimanualEnv(task, record=True)
    expert = make_expert(env)
    for seed in range(3):
        trajectory = rollout(env, expert, seed).trajectory
        commanded = trajectory["keyframe_ends"]
        found = discover_keyframes(
            trajectory["joint_vel"], trajectory["joint_pos"], trajectory["gripper_command"]
        )
        nearest = np.abs(found[None, :] - commanded[:, None]).min(axis=1)
        assert np.all(nearest <= 10), (seed, commanded, found)
        assert len(found) <= len(commanded) + 1, (seed, commanded, found)
        assert found[-1] == len(trajectory["time"]) - 1


def test_every_boundary_of_the_rule_on_a_hand_made_trajectory():
    """Each clause of the rule at its boundary, on one joint and one gripper whose keyframes
    are known by hand (thresholds powers of two, so every comparison is exact)."""
    rule = KeyframeRule(velocity_threshold=0.125, rest_threshold=0.0078125, min_motion=0.015625)
    moving, slow, rest = 1.0, 0.03125, 0.00390625
    n = 50
    speed = np.full(n, moving)
    position = 0.1 * np.arange(n)
    gripper = np.zeros(n)
    gripper[35:] = 1.0  # a grasp at frame 35: frames 34-36 are not steady (i-2 .. i+1)

    def stop(frames, speeds, at=None, value=None):
        speed[frames] = speeds
        if at is not None:
            position[at] = value

    stop([3, 4], [slow, rest], 4, 0.0)  # back where frame 0 was: not a keyframe
    stop([8, 9, 10], [0.125] * 3, 8, 1.0)  # speed at the threshold is stopped; none at rest
    stop([13, 14, 15], [rest, slow, 0.0078125], 15, 2.0)  # at rest includes the threshold
    stop([18, 19], [slow, rest], 19, 2.015625)  # moved exactly min_motion: a keyframe
    stop([23, 24], [slow, rest], 24, 3.0)  # followed by a stop within min_motion: dropped
    stop([27, 28], [slow, rest], 28, 3.0078125)
    stop([32, 33], [slow, rest], 33, 4.0)  # arriving at the grasp
    stop([34, 35, 36], [3 / 256] * 3)  # stopped and slowest, but the gripper changes
    stop([37, 38, 39], [4 / 256, slow, slow], 37, 4.0)  # closed: the same pose, a new keyframe
    stop([42, 43, 44], [0.0625, slow, 0.0625], 43, 5.0)  # none at rest: the slowest frame
    stop([47, 48], [slow, rest], 48, 6.0)  # next to the last frame: dropped
    keyframes = discover_keyframes(speed[:, None], position[:, None], gripper[:, None], rule)
    assert keyframes.dtype == np.int64
    assert keyframes.tolist() == [8, 15, 19, 28, 33, 37, 43, 49]
    # a stop at the very end is the last keyframe once; one frame has no keyframe
    speed[46:] = rest
    ending = discover_keyframes(speed[:, None], position[:, None], gripper[:, None], rule)
    assert ending.tolist() == [8, 15, 19, 28, 33, 37, 43, 49]
    late = np.ones((10, 1))
    late[8] = 0.0  # the only stop, next to the last frame
    assert discover_keyframes(late, np.arange(10.0)[:, None], np.zeros((10, 1))).tolist() == [9]
    single = discover_keyframes(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)))
    assert single.dtype == np.int64 and single.tolist() == []


def test_a_stop_back_at_the_previous_keyframe_and_the_last_two_stops():
    """A stop back within ``min_motion`` of the previous keyframe is dropped even where the
    stop between them moved (P, Z, X: Z is dropped for X, X for P); of the last two stops
    within ``min_motion`` of each other the first is dropped (its following stop, not the
    episode's end, decides); a stop at frame 1 is a keyframe."""
    rule = KeyframeRule(velocity_threshold=0.125, rest_threshold=0.0078125, min_motion=0.015625)
    moving, rest = 1.0, 0.00390625
    n = 40
    speed = np.full(n, moving)
    position = 0.1 * np.arange(n)
    stops = (
        (6, 1.0),
        (12, 1 + 5 / 256),
        (18, 1 + 2 / 256),
        (24, 3.0),
        (30, 5.0),
        (36, 5 + 2 / 256),
    )
    for frame, value in stops:
        speed[[frame - 1, frame]] = rest
        position[frame] = value
    gripper = np.zeros((n, 1))
    keyframes = discover_keyframes(speed[:, None], position[:, None], gripper, rule)
    # 12 moved from 6 but is within min_motion of 18; 18 is back within it of 6; 30 is
    # within it of 36, the last stop (the end, frame 39, is far from both)
    assert keyframes.tolist() == [6, 24, 36, 39]

    early = np.full(20, moving)
    early[1] = rest
    jump = 0.1 * np.arange(20.0)
    jump[1] = 0.5  # at rest, moved from frame 0: the episode's first keyframe
    assert discover_keyframes(early[:, None], jump[:, None], np.zeros((20, 1)), rule).tolist() == [
        1,
        19,
    ]


def test_discovery_refuses_misaligned_inputs_by_their_shapes():
    message = (
        r"joint_vel, joint_pos and gripper_state must share a non-empty time axis, got "
        r"\(5, 3\), \(4, 3\), \(5, 2\)"
    )
    with pytest.raises(ValueError, match=message):
        discover_keyframes(np.zeros((5, 3)), np.zeros((4, 3)), np.ones((5, 2)))
    with pytest.raises(ValueError, match=r"got \(0, 3\), \(0, 3\), \(0, 2\)"):
        discover_keyframes(np.zeros((0, 3)), np.zeros((0, 3)), np.ones((0, 2)))
    with pytest.raises(ValueError, match=r"got \(5, 3\), \(5, 3\), \(4, 2\)"):
        discover_keyframes(np.zeros((5, 3)), np.zeros((5, 3)), np.ones((4, 2)))
