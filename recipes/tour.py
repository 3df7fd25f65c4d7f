"""A tour of the lower layers: robots, graph, IK, a task and its expert.

Run with ``python recipes/tour.py``. Loads both bimanual robots, prints their joints and
spatial-temporal graphs, solves a bimanual IK for the Panda pair and renders it to
``outputs/tour/panda.png``; then runs the scripted lift_ball expert through the keyframe
controller for a few seeded episodes and saves the first one's start and end frames to
``outputs/tour/lift_ball.png``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from PIL import Image

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.pictures import episode_picture
from kstar_rl.geometry import matrix_to_quaternion
from kstar_rl.robots import (
    BimanualIK,
    Kinematics,
    MissingRobotAssetsError,
    RobotGraph,
    make_robot,
)
from kstar_rl.robots.preview import render_robot


def describe(name: str) -> None:
    robot = make_robot(name)
    graph = RobotGraph(robot)
    print(f"\n== {name}: {robot.n_joints} arm joints, description {robot.description_path.name}")
    for arm in robot.arms.values():
        lo, hi = robot.joint_limits[robot.arm_slice(arm.name)].T
        base = np.round(arm.base_pose.position, 3).tolist()
        print(f"  {arm.name:5s} base {base}, TCP {arm.tcp_frame}")
        for joint, a, b in zip(arm.joint_names, lo, hi, strict=True):
            print(f"    {joint:28s} [{a:+.3f}, {b:+.3f}] rad")
        print(f"    grippers {arm.gripper_joint_names}")
    print(f"  {graph}")
    print(f"  edges per timestep: {graph.step_edges.tolist()}")


def solve_panda_ik():
    """Reach 15 cm forward and 10 cm down from home with both TCPs, pointing straight down."""
    robot = make_robot("panda")
    fk = Kinematics(robot, torch.float64)
    home = fk(torch.as_tensor(robot.home))
    down = np.array([0.0, 1.0, 0.0, 0.0])  # TCP z axis along world -z
    targets = {
        arm: (home.tcp_positions[k].numpy() + [0.15, 0.0, -0.10], down)
        for k, arm in enumerate(robot.arm_names)
    }
    ik = BimanualIK(robot)
    start = time.perf_counter()
    result = ik.solve(targets, robot.home)
    elapsed = (time.perf_counter() - start) * 1e3
    print(f"\n== bimanual IK on the Panda pair ({elapsed:.2f} ms)")
    reached = fk(torch.as_tensor(result.joints))
    for k, arm in enumerate(robot.arm_names):
        quat = np.round(matrix_to_quaternion(reached.tcp_rotations[k].numpy()), 3).tolist()
        where = np.round(reached.tcp_positions[k].numpy(), 3).tolist()
        print(
            f"  {arm:5s} success={bool(result.success[k])} "
            f"position error {result.position_error[k] * 1e3:.3f} mm, "
            f"orientation error {result.orientation_error[k]:.2e} rad, "
            f"iterations {result.iterations[k]}; TCP at "
            f"{where} quat {quat}"
        )
    return robot, result.joints


def run_expert(task: str, episodes: int, out: Path) -> None:
    """A few seeded expert episodes through the keyframe controller, and a picture."""
    env = BimanualEnv(task)
    expert = make_expert(env)
    print(f"\n== {task}: {env.task.instruction!r}, scripted expert, {episodes} seeded episodes")
    wins = 0
    for seed in range(episodes):
        start = time.perf_counter()
        episode = rollout(env, expert, seed)
        wins += episode.success
        print(
            f"  seed {seed}: success={episode.success} after {episode.keyframe_steps} keyframes, "
            f"{env.data.time:.1f} s simulated in {time.perf_counter() - start:.2f} s"
        )
    env.close()
    print(f"  success {wins}/{episodes}")
    path = out / f"{task}.png"
    Image.fromarray(episode_picture(task, seed=0)[0]).save(path)
    print(f"  start (top) and end (bottom) frames: {path.resolve()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("outputs/tour"), help="output folder")
    parser.add_argument("--episodes", type=int, default=5, help="expert episodes to run")
    args = parser.parse_args()
    for name in ("panda", "aloha"):
        try:
            describe(name)
        except MissingRobotAssetsError as err:
            print(f"\n== {name}: skipped ({err})")
    robot, joints = solve_panda_ik()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "panda.png"
    Image.fromarray(render_robot(robot, joints)).save(path)
    print(f"\nPicture of the bimanual Panda at the IK solution: {path.resolve()}")
    run_expert("lift_ball", args.episodes, args.out)


if __name__ == "__main__":
    main()
