"""Simulation speed of each task scene: raw mj_step rate vs the env's dense step, keyframe
step wall time, and render time per camera.

    python bench/env_speed.py [--tasks lift_ball push_box]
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


def raw_step_rate(env: BimanualEnv, steps: int = 5000) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(env.model, env.data)
    return steps / (time.perf_counter() - start)


def dense_step_rate(task: str, steps: int = 300) -> float:
    """Physics steps per second through the env's joint mode (one action = one control step)."""
    env = BimanualEnv(task, action_mode="joint")
    obs, _ = env.reset(seed=0)
    action = np.concatenate([obs["joint_pos"], [1.0, 1.0]])
    start = time.perf_counter()
    for _ in range(steps):
        env.step(action)
    rate = steps * env.controller.substeps / (time.perf_counter() - start)
    env.close()
    return rate


def keyframe_steps(task: str, episodes: int = 3) -> tuple[list[float], float]:
    """Wall time of each expert keyframe step, and physics steps per second over them."""
    env = BimanualEnv(task)
    expert = make_expert(env)
    times, physics = [], 0
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        expert.reset(expert_rng(seed))
        while (action := expert.act(obs)) is not None:
            start = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            times.append(time.perf_counter() - start)
            physics += int(info["physics_steps"])
            if terminated or truncated:
                break
    env.close()
    return times, physics / sum(times)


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
    args = parser.parse_args()
    print("\n### Physics and env step rates\n")
    print(
        "| task | raw mj_step / s | env dense (joint mode) physics steps / s | overhead | "
        "keyframe mode physics steps / s | overhead | keyframe step median ms | p90 ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for task in args.tasks:
        env = BimanualEnv(task)
        raw = raw_step_rate(env)
        env.close()
        dense = dense_step_rate(task)
        times, keyframe_rate = keyframe_steps(task)
        print(
            f"| {task} | {raw:,.0f} | {dense:,.0f} | {raw / dense - 1:.0%} | "
            f"{keyframe_rate:,.0f} | {raw / keyframe_rate - 1:.0%} | "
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
