"""gym-aloha's transfer cube end to end at tiny scale: expert episodes into a store, an image
policy trained on them, one evaluation episode through a TorchRL collector, judged by
gym-aloha's success rule."""

from __future__ import annotations

import numpy as np
from tiny_image import tiny_image_settings

from kstar_rl.checkpoints import load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.training import train

TASK = "aloha_transfer_cube"
VISION = dict(image_size=16, patch_size=8, hidden=16, layers=1, heads=2, mlp=32, shift=2)
MODEL = {"denoiser_hidden": 32, "state_hidden": 32, "fusion_hidden": 32, "vision": VISION}


def test_transfer_cube_collects_trains_and_evaluates(tmp_path):
    vision = VisionConfig(**{**vars(KStarConfig.image_cpu().vision), **VISION})
    observation = KStarConfig.image_cpu(vision=vision).observation
    store = str(tmp_path / "transfer_cube.zarr")
    report = collect(store, CollectionConfig.for_policy(TASK, 2, observation))
    assert report.committed == 2 and not report.failed  # the expert succeeds on seeds 0, 1
    storage = ZarrStorage(store)
    assert storage.attributes["robot"] == "aloha"
    assert storage.frame_shape(("rgb", "overhead")) == (16, 16, 3)
    lengths = np.diff(storage.episode_ends, prepend=0)
    assert np.all(lengths <= 301)  # reset + gym-aloha's 300 control steps at most
    result = train(tiny_image_settings(store, tmp_path / "run", MODEL))
    assert np.isfinite(result["losses"][-1][1])
    summary = evaluate(load_policy(result["checkpoint"]), TASK, episodes=1).summary()
    assert summary["episodes"] == 1 and summary["errors"] == 0
    assert 1 <= summary["mean_keyframe_steps"] <= 25
    assert sum(summary["stages"].values()) == 1  # gym-aloha's stage (0-4) of the episode
