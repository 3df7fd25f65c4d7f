"""Kinematics benchmark: FK throughput, graph-feature latency, bimanual IK solve times.

    python bench/kinematics.py [--compile] [--ik-targets 500]

Prints one markdown table per measurement (numbers for docs/performance.md). Timings are
wall-clock medians over repeats on this machine; quote ratios across machines, not absolutes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np
import torch

from kstar_rl.geometry import matrix_to_quaternion
from kstar_rl.robots import BimanualIK, Kinematics, RobotGraph, make_robot


def timed(fn, repeats: int, warmup: int = 3) -> float:
    """Median seconds per call."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def random_joints(robot, n, seed=0):
    lo, hi = robot.joint_limits.T
    return np.random.default_rng(seed).uniform(lo, hi, size=(n, robot.n_joints))


def bench_fk(robots, compile_fk: bool):
    print("\n### Forward kinematics (configurations / s)\n")
    print("| robot | dtype | mode | batch 1 | batch 64 | batch 1024 |")
    print("|---|---|---|---|---|---|")
    for robot in robots:
        for dtype in (torch.float32, torch.float64):
            fk = Kinematics(robot, dtype)
            modes = [("eager", fk)]
            if compile_fk:
                modes.append(("compiled", torch.compile(fk.__call__, dynamic=False)))
            for mode, fn in modes:
                cells = []
                for batch in (1, 64, 1024):
                    q = torch.as_tensor(random_joints(robot, batch), dtype=dtype)
                    seconds = timed(lambda fn=fn, q=q: fn(q), repeats=50 if batch < 1024 else 20)
                    cells.append(f"{batch / seconds:,.0f}")
                print(f"| {robot.name} | {str(dtype)[6:]} | {mode} | " + " | ".join(cells) + " |")


def bench_graph(robots):
    print("\n### Robot-graph node features (T = 3, float32)\n")
    print("| robot | input | batch | ms / call | µs / observation |")
    print("|---|---|---|---|---|")
    for robot in robots:
        graph, fk = RobotGraph(robot), Kinematics(robot)
        for batch in (1, 64):
            q = torch.as_tensor(random_joints(robot, batch * 3), dtype=torch.float32)
            q = q.reshape(batch, 3, -1)
            positions = fk(q).joint_positions
            for label, fn in (
                ("FK joint positions", lambda p=positions, g=graph: g.node_features(p)),
                (
                    "joint angles (FK included)",
                    lambda q=q, g=graph, fk=fk: g.features_from_joint_angles(q, fk),
                ),
            ):
                seconds = timed(fn, repeats=200)
                print(
                    f"| {robot.name} | {label} | {batch} | {seconds * 1e3:.3f} | "
                    f"{seconds / batch * 1e6:.1f} |"
                )


def ik_targets(robot, joints):
    out = Kinematics(robot, torch.float64)(torch.as_tensor(joints))
    pos, rot = out.tcp_positions.numpy(), out.tcp_rotations.numpy()
    return [
        {a: (pos[i, k], matrix_to_quaternion(rot[i, k])) for k, a in enumerate(robot.arm_names)}
        for i in range(len(joints))
    ]


def bench_ik(robots, n_targets: int):
    print("\n### Bimanual IK (PlaCo), both arms per solve, from the home pose\n")
    print(
        "| robot | targets | success (both arms) | median ms | p95 ms | "
        "median iterations / arm | first-attempt success / arm |"
    )
    print("|---|---|---|---|---|---|---|")
    for robot in robots:
        lo, hi = robot.joint_limits.T
        rng = np.random.default_rng(1)
        sets = {
            "random in-limit configurations": random_joints(robot, n_targets, seed=2),
            "local: home ± 0.2 rad": np.clip(
                robot.home + rng.uniform(-0.2, 0.2, (n_targets, robot.n_joints)), lo, hi
            ),
        }
        for label, joints in sets.items():
            ik = BimanualIK(robot)
            results, seconds = [], []
            for target in ik_targets(robot, joints):
                start = time.perf_counter()
                results.append(ik.solve(target, robot.home))
                seconds.append(time.perf_counter() - start)
            success = np.mean([r.all_success for r in results])
            iterations = np.median(np.concatenate([r.iterations for r in results]))
            first = np.mean(np.concatenate([r.attempts == 1 for r in results]))
            print(
                f"| {robot.name} | {label} | {success:.1%} | {np.median(seconds) * 1e3:.2f} | "
                f"{np.percentile(seconds, 95) * 1e3:.2f} | {iterations:.0f} | {first:.1%} |"
            )
        far = {
            a: (np.asarray(robot.arms[a].base_pose.position) + [2.0, 0, 0], [1, 0, 0, 0])
            for a in robot.arm_names
        }
        home = robot.home
        seconds = timed(lambda far=far, ik=ik, home=home: ik.solve(far, home), repeats=5, warmup=1)
        print(f"| {robot.name} | unreachable (2 m away) | 0.0% | {seconds * 1e3:.2f} | – | – | – |")


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--compile", action="store_true", help="also time torch.compile'd FK")
    parser.add_argument("--ik-targets", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(os.cpu_count() or 1)
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    robots = [make_robot("panda"), make_robot("aloha")]
    bench_fk(robots, args.compile)
    bench_graph(robots)
    bench_ik(robots, args.ik_targets)


if __name__ == "__main__":
    main()
