"""Numerical regression: a seeded model's losses and samples are pinned (like LeRobot's artifacts).

A change to the model's numbers fails here on purpose. When the change is intended, rewrite
the artifact with ``KSTAR_RL_UPDATE_ARTIFACTS=1 pytest tests/modules/test_regression.py`` and
say why in the commit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss
from kstar_rl.modules.example_batch import policy_batch

ARTIFACTS = Path(__file__).parent / "artifacts"


def outputs(robot: str) -> dict:
    torch.manual_seed(1234)
    model = KStarDiffuser(KStarConfig.cpu(robot=robot)).eval()
    batch = policy_batch(robot, batch=2, seed=7)
    losses = KStarDiffuserLoss(model)(batch, generator=torch.Generator().manual_seed(0))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = KStarActor(model, seed=3)(batch.select("observation").clone())
    return {
        "diffusion_mse": float(losses["diffusion_mse"]),
        "joint_mse": float(losses["joint_mse"]),
        "action_chunk": out["action_chunk"].flatten().tolist(),
        "predicted_joint_pos": out["predicted_joint_pos"].flatten().tolist(),
    }


@pytest.mark.parametrize("robot", ["panda", "aloha"])
def test_seeded_outputs_are_pinned(robot):
    path = ARTIFACTS / f"kstar_cpu_{robot}.json"
    got = outputs(robot)
    if os.environ.get("KSTAR_RL_UPDATE_ARTIFACTS") == "1":
        path.write_text(json.dumps(got, indent=1) + "\n")
    expected = json.loads(path.read_text())
    for key, value in expected.items():
        torch.testing.assert_close(
            torch.tensor(got[key]),
            torch.tensor(value),
            rtol=1e-4,
            atol=1e-5,
            msg=f"{robot} {key} changed",
        )


def test_deterministic_exploration_repeats_and_random_differs():
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    observation = policy_batch(batch=2).select("observation")
    actor = KStarActor(model)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        first = actor(observation.clone())["action"]
        second = actor(observation.clone())["action"]
    torch.testing.assert_close(first, second)
    with set_exploration_type(ExplorationType.RANDOM):
        third = actor(observation.clone())["action"]
        fourth = actor(observation.clone())["action"]
    assert not torch.allclose(third, fourth)


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_deterministic_rows_sample_as_they_would_alone(sampler):
    """Evaluation over several envs must not depend on how many are batched together."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    observation = policy_batch(batch=3, seed=1).select("observation")
    actor = KStarActor(model, steps=4, sampler=sampler)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        batched = actor(observation.clone())["action_chunk"]
        alone = torch.cat([actor(observation[i : i + 1].clone())["action_chunk"] for i in range(3)])
    torch.testing.assert_close(batched, alone, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(batched[0], batched[1])  # the rows' observations differ
