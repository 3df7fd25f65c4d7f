"""Simulation speed of each task scene: raw mj_step rate vs the env's dense step, keyframe
step wall time, and render time per camera.

    python bench/env_speed.py [--tasks lift_ball push_box] [--dense-steps 300] [--dense-only]

Two ratios per mode, against the targets of docs/performance.md (dense <= 1.25x, keyframe
<= 1.3x): env wall time over the raw ``mj_step`` time of the same number of physics steps in
the scene at rest ("vs raw"), and env wall time over the time spent inside ``mj_step`` during
those very env steps ("vs own physics": the same states, contacts included, so the ratio is the
env's own layer: IK, servo references, observations, contact and success checks). The second
times every ``mj_step`` call through a wrapper, whose cost (~0.3 us a call) counts as physics.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from kstar_rl.envs import TASKS, BimanualEnv, CameraConfig, Task
from kstar_rl.envs.cameras import CameraRig
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng
from kstar_rl.envs.scene import CAMERAS

# the library's own tasks (gym-aloha's step through gym-aloha: not what this measures)
OWN_TASKS = sorted(name for name, task in TASKS.items() if task.entry_point == Task.entry_point)


class PhysicsClock:
    """Times every ``mujoco.mj_step`` call while active (the env calls it through the module)."""

    def __init__(self):
        self.seconds = 0.0
        self._step = mujoco.mj_step

    def __enter__(self):
        step, clock = self._step, time.perf_counter

        def timed(*args):
            start = clock()
            step(*args)
            self.seconds += clock() - start

        mujoco.mj_step = timed
        return self

    def __exit__(self, *exc):
        mujoco.mj_step = self._step


def raw_step_rate(env: BimanualEnv, steps: int = 5000) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(env.model, env.data)
    return steps / (time.perf_counter() - start)


def dense_step_rate(task: str, steps: int = 300) -> tuple[float, float]:
    """(physics steps per second through the env's joint mode, one action = one control step;
    env time over its own mj_step time)."""
    env = BimanualEnv(task, action_mode="joint")
    obs, _ = env.reset(seed=0)
    action = np.concatenate([obs["joint_pos"], [1.0, 1.0]])
    for _ in range(20):
        env.step(action)
    with PhysicsClock() as physics:
        start = time.perf_counter()
        for _ in range(steps):
            env.step(action)
        wall = time.perf_counter() - start
    env.close()
    return steps * env.controller.substeps / wall, wall / physics.seconds


def keyframe_steps(task: str, episodes: int = 3) -> tuple[list[float], float, float]:
    """(wall time of each expert keyframe step, physics steps per second over them, their
    wall time over their own mj_step time)."""
    env = BimanualEnv(task)
    expert = make_expert(env)
    times, physics = [], 0
    clock = PhysicsClock()
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        expert.reset(expert_rng(seed))
        while (action := expert.act(obs)) is not None:
            with clock:
                start = time.perf_counter()
                obs, _, terminated, truncated, info = env.step(action)
                times.append(time.perf_counter() - start)
            physics += int(info["physics_steps"])
            if terminated or truncated:
                break
    env.close()
    return times, physics / sum(times), sum(times) / clock.seconds


def render_ms(task: str, size: int, repeats: int = 20) -> dict[str, float]:
    env = BimanualEnv(task)
    env.reset(seed=0)
    out = {}
    for name in CAMERAS:
        rig = CameraRig(env.model, CameraConfig((name,), size, size))
        rig.render(env.data)
        start = time.perf_counter()
        for _ in range(repeats):
            rig.render(env.data)
        out[name] = (time.perf_counter() - start) / repeats * 1e3
        rig.close()
    env.close()
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", nargs="*", default=OWN_TASKS)
    parser.add_argument("--dense-only", action="store_true", help="only dense vs own physics")
    parser.add_argument("--dense-steps", type=int, default=300)
    args = parser.parse_args()
    if args.dense_only:
        print("| task | dense vs own physics (target <= 1.25x) |\n|---|---|")
        for task in args.tasks:
            print(f"| {task} | {dense_step_rate(task, args.dense_steps)[1]:.2f}x |")
        return
    print("\n### Physics and env step rates\n")
    print(
        "| task | raw mj_step / s | dense physics steps / s | dense vs raw | dense vs own "
        "physics (target <= 1.25x) | keyframe physics steps / s | keyframe vs raw | keyframe "
        "vs own physics (target <= 1.3x) | keyframe step median ms | p90 ms |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for task in args.tasks:
        env = BimanualEnv(task)
        raw = raw_step_rate(env)
        env.close()
        dense, dense_own = dense_step_rate(task, args.dense_steps)
        times, keyframe_rate, keyframe_own = keyframe_steps(task)
        print(
            f"| {task} | {raw:,.0f} | {dense:,.0f} | {raw / dense:.2f}x | {dense_own:.2f}x | "
            f"{keyframe_rate:,.0f} | {raw / keyframe_rate:.2f}x | {keyframe_own:.2f}x | "
            f"{statistics.median(times) * 1e3:.0f} | {np.percentile(times, 90) * 1e3:.0f} |"
        )
    print("\n### Render time per camera (RGB, no shadows, no multisampling), ms\n")
    print("| size | " + " | ".join(CAMERAS) + " |")
    print("|---|" + "---|" * len(CAMERAS))
    for size in (128, 256):
        ms = render_ms(args.tasks[0], size)
        print(f"| {size}x{size} | " + " | ".join(f"{ms[c]:.1f}" for c in CAMERAS) + " |")


if __name__ == "__main__":
    main()
