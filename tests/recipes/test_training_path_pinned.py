"""What training computes, pinned per preset and policy: the store, the first batch, the losses
of the first steps and the weights after them.

A change anywhere on the path (collection, store encoding, windows, normalisation, the model,
the loss, the optimiser) fails here, so its author re-runs or marks the result cells it moves
(docs/results). When the change is intended, rewrite the artifacts with
``KSTAR_RL_UPDATE_ARTIFACTS=1 pytest tests/recipes/test_training_path_pinned.py`` and say why
in the commit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from tiny_image import TINY_IMAGE_SIZE, tiny_image_observation

from kstar_rl.checkpoints import load_checkpoint
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.data.fingerprint import store_fingerprint
from kstar_rl.training import TrainSettings, build_run, train

ARTIFACTS = Path(__file__).parent / "artifacts"
STEPS = 3
TINY_UNET = {"down_dims": (32, 64), "step_embedding": 16, "n_groups": 8, "min_horizon": 4}
CASES = {  # name: (preset, policy, model overrides)
    "cpu_kstar": ("cpu", "kstar", {}),
    "cpu_dp": ("cpu", "dp", TINY_UNET),
    "image_cpu_kstar": ("image_cpu", "kstar", {"vision": {"image_size": TINY_IMAGE_SIZE}}),
}


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, str]:
    """Two lift_ball demonstrations per setting, recorded by this code."""
    folder = tmp_path_factory.mktemp("pinned")
    low_dim, image = str(folder / "low_dim.zarr"), str(folder / "image.zarr")
    collect(low_dim, CollectionConfig("lift_ball", 2))
    collect(image, CollectionConfig.for_policy("lift_ball", 2, tiny_image_observation()))
    return {"cpu": low_dim, "image_cpu": image}


def training_path(store: str, out: Path, preset: str, policy: str, model: dict) -> dict:
    settings = TrainSettings(
        store=store,
        out_dir=str(out),
        preset=preset,
        policy=policy,
        steps=STEPS,
        batch_size=4,
        warmup_steps=1,
        log_every=1,
        progress=False,
        logger="",
        device="cpu",
        model=model,
    )
    first = build_run(settings).buffer.sample()  # what the run's first step trains on
    result = train(settings)
    weights = load_checkpoint(result["checkpoint"])["model"]
    return {
        "store": store_fingerprint(store),
        "first_batch": {
            "/".join(k) if isinstance(k, tuple) else k: float(first.get(k).double().sum())
            for k in sorted(first.keys(True, True), key=str)
        },
        "losses": [loss for _, loss in result["losses"]],
        "weights_square_sum": float(sum(v.double().square().sum() for v in weights.values())),
    }


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_training_path_is_pinned(case, stores, tmp_path):
    preset, policy, model = CASES[case]
    got = training_path(stores[preset], tmp_path / case, preset, policy, model)
    path = ARTIFACTS / f"training_path_{case}.json"
    if os.environ.get("KSTAR_RL_UPDATE_ARTIFACTS") == "1":
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, indent=1) + "\n")
    expected = json.loads(path.read_text())
    assert got["store"] == expected["store"], f"{case}: the demonstrations recorded changed"
    assert got["first_batch"].keys() == expected["first_batch"].keys(), f"{case}: batch keys"
    for key, value in expected["first_batch"].items():
        assert got["first_batch"][key] == pytest.approx(value, rel=1e-5, abs=1e-6), (
            f"{case}: the first batch's {key} changed"
        )
    torch.testing.assert_close(
        torch.tensor(got["losses"]), torch.tensor(expected["losses"]), rtol=1e-4, atol=1e-6
    )
    assert got["weights_square_sum"] == pytest.approx(expected["weights_square_sum"], rel=1e-5)
