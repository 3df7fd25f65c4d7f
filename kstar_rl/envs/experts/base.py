"""Scripted experts: task-frame waypoints -> TCP keyframes through the env's controller.

An expert plans from the state at reset (and may re-plan from the observation), with small
random variation so that demonstrations differ. `rollout` runs one seeded episode and returns
the dense trajectory with the keyframes marked.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from kstar_rl.envs.keyframe_env import KeyframeEnv
from kstar_rl.geometry import matrix_to_quaternion
from kstar_rl.keys import SUCCESS

OPEN, CLOSED = 1.0, 0.0
EXPERT_SEED_OFFSET = 7919  # the expert's variation is drawn apart from the env's placement


def expert_rng(seed: int) -> np.random.Generator:
    """The generator of the expert's random variation for episode ``seed``."""
    return np.random.default_rng(seed + EXPERT_SEED_OFFSET)


def keyframe(poses) -> np.ndarray:
    """Env action from ``[(position, rotation 3x3, opening)] * 2`` (left, right)."""
    parts = []
    for position, rotation, opening in poses:
        parts += [np.asarray(position, float), matrix_to_quaternion(rotation), [opening]]
    return np.concatenate(parts).astype(np.float32)


def toward(direction, current) -> np.ndarray:
    """``direction`` or its opposite, whichever is nearer ``current``: a parallel gripper is
    symmetric, and the nearer of its two finger directions spares the wrist a half-turn."""
    direction = np.asarray(direction, dtype=np.float64)
    return direction if np.dot(direction, current) >= 0 else -direction


class Expert(abc.ABC):
    """A scripted keyframe policy for one task."""

    task_name: ClassVar[str]

    def __init__(self, env: KeyframeEnv):
        if env.task.name != self.task_name:
            raise ValueError(
                f"{type(self).__name__} solves {self.task_name!r}, not {env.task.name!r}"
            )
        self.env = env
        self._plan: list[np.ndarray] = []

    @abc.abstractmethod
    def plan(self, rng: np.random.Generator) -> list[np.ndarray]:
        """The keyframe actions for the episode that was just reset."""

    def reset(self, rng: np.random.Generator) -> None:
        self._plan = list(self.plan(rng))

    def act(self, observation: dict) -> np.ndarray | None:
        """The next keyframe, or None when the plan is exhausted."""
        return self._plan.pop(0) if self._plan else None


@dataclass
class Episode:
    """One expert rollout."""

    seed: int
    success: bool
    keyframe_steps: int
    actions: np.ndarray  # [K, action_dim] the keyframes sent
    infos: list[dict] = field(default_factory=list)
    trajectory: dict[str, np.ndarray] | None = None  # dense frames (env.record=True)


def rollout(env: KeyframeEnv, expert: Expert, seed: int) -> Episode:
    """Run the expert for one episode from ``env.reset(seed=seed)``."""
    observation, _ = env.reset(seed=seed)
    expert.reset(expert_rng(seed))
    actions, infos, success = [], [], False
    for _ in range(env.max_episode_steps):
        action = expert.act(observation)
        if action is None:
            break
        observation, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        infos.append(info)
        success = bool(info[SUCCESS])
        if terminated or truncated:
            break
    return Episode(
        seed=seed,
        success=success,
        keyframe_steps=len(actions),
        actions=np.array(actions),
        infos=infos,
        trajectory=env.dense_trajectory() if env.record else None,
    )
