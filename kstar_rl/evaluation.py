"""Evaluating a policy on seeded episodes: success with a confidence interval, failure modes,
and a few rollouts as a GIF.

Episodes run through TorchRL: the task's TorchRL env with `KeyframeHistory`, rolled out by
``env.rollout`` with the actor. Evaluation seeds start at ``EVAL_SEED_OFFSET``, far from the
demonstration seeds (0, 1, ...). An episode that raises is recorded as a failure with its error,
and evaluation goes on.
"""

from __future__ import annotations

import json
import math
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.data.windows import OBSERVATION_KEYS
from kstar_rl.envs import make_env
from kstar_rl.modules import KStarActor, KStarDiffuser
from kstar_rl.transforms import KeyframeHistory, frame_ranks_from_spec

EVAL_SEED_OFFSET = 100_000


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    keyframe_steps: int
    ik_failure: bool
    self_collision: bool
    error: str = ""


@dataclass
class EvaluationReport:
    task: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    seconds: float = 0.0
    video: str | None = None

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def summary(self) -> dict:
        n = len(self.episodes)
        successes = sum(e.success for e in self.episodes)
        low, high = wilson_interval(successes, n)
        return {
            "task": self.task,
            "episodes": n,
            "success_rate": successes / max(n, 1),
            "success_ci95": [low, high],
            "ik_failure_rate": float(np.mean([e.ik_failure for e in self.episodes])) if n else 0.0,
            "self_collision_rate": float(np.mean([e.self_collision for e in self.episodes]))
            if n
            else 0.0,
            "mean_keyframe_steps": float(np.mean([e.keyframe_steps for e in self.episodes]))
            if n
            else 0.0,
            "errors": sum(bool(e.error) for e in self.episodes),
            "seconds": self.seconds,
            "video": self.video,
        }

    def table(self) -> str:
        s = self.summary()
        low, high = s["success_ci95"]
        return (
            "| task | episodes | success | 95% CI | IK failure | self-collision | keyframes "
            "| errors |\n|---|---|---|---|---|---|---|---|\n"
            f"| {s['task']} | {s['episodes']} | {s['success_rate']:.0%} | {low:.0%}–{high:.0%} | "
            f"{s['ik_failure_rate']:.0%} | {s['self_collision_rate']:.0%} | "
            f"{s['mean_keyframe_steps']:.1f} | {s['errors']} |"
        )

    def write_json(self, path: Path) -> None:
        data = {"summary": self.summary(), "episodes": [asdict(e) for e in self.episodes]}
        path.write_text(json.dumps(data, indent=1))


def policy_env(task: str, history: int, render: bool = False) -> TransformedEnv:
    """The task's TorchRL env with the keyframe history the policy reads."""
    env = make_env(task, render_mode="rgb_array" if render else None)
    keys = [("observation", k) for k in OBSERVATION_KEYS]
    return TransformedEnv(
        env, KeyframeHistory(history, frame_ranks_from_spec(env.observation_spec, keys))
    )


def evaluate(
    model: KStarDiffuser,
    task: str,
    episodes: int,
    first_seed: int = EVAL_SEED_OFFSET,
    steps: int | None = None,
    video_episodes: int = 2,
    out_dir: str | Path | None = None,
    progress=None,
) -> EvaluationReport:
    """Roll the policy out on ``episodes`` seeded episodes of ``task``."""
    started = time.perf_counter()
    actor = KStarActor(model.eval(), steps=steps)
    env = policy_env(task, model.config.history, render=video_episodes > 0)
    report = EvaluationReport(task)
    frames: list[np.ndarray] = []
    gym_env = env.base_env._env.unwrapped  # the BimanualEnv, for its limit and renders
    for k in range(episodes):
        seed = first_seed + k
        record = k < video_episodes
        try:
            env.set_seed(seed)
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.inference_mode():
                start = env.reset()
                if record:
                    frames.append(gym_env.render())
                rollout = env.rollout(
                    gym_env.max_episode_steps,
                    actor,
                    callback=(lambda *_: frames.append(gym_env.render())) if record else None,
                    auto_reset=False,
                    tensordict=start,
                    break_when_any_done=True,
                )
            after = rollout["next"]
            report.episodes.append(
                EpisodeResult(
                    seed=seed,
                    success=bool(after["success"].any()),
                    keyframe_steps=int(rollout.shape[0]),
                    ik_failure=bool(after["ik_failure"].any()),
                    self_collision=bool(after["self_collision"].any()),
                )
            )
        except Exception as error:  # one bad episode is a failure, not the end of evaluation
            reason = f"{type(error).__name__}: {error}\n{traceback.format_exc(limit=3)}"
            report.episodes.append(EpisodeResult(seed, False, 0, False, False, reason))
        if progress:
            progress(report)
    env.close()
    report.seconds = time.perf_counter() - started
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        if frames:
            video = out / f"{task}_rollouts.gif"
            images = [Image.fromarray(f) for f in frames if f is not None]
            images[0].save(video, save_all=True, append_images=images[1:], duration=400, loop=0)
            report.video = str(video)
        report.write_json(out / f"{task}_evaluation.json")
    return report
