"""Policies as artifacts: a pretrained folder reloads the same policy, refuses what it is not."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file
from tiny_clip import TEXT_DIM

from kstar_rl.checkpoints import load_policy
from kstar_rl.modules import KStarConfig, KStarDiffuser
from kstar_rl.modules.example_batch import policy_batch

SMALL = dict(denoiser_hidden=32, state_hidden=32, fusion_hidden=32, graph_hidden=8)


def statistics():
    """Statistics unlike the robot's defaults, so that a reload that dropped them would differ."""
    batch = policy_batch(seed=3)
    positions = batch["observation", "tcp_pose"][..., :3].reshape(-1, 3)
    low, high = positions.min(0).values - 0.01, positions.max(0).values + 0.01
    pose_low = torch.cat([low, -torch.ones(4)]).expand(2, 7)
    pose_high = torch.cat([high, torch.ones(4)]).expand(2, 7)
    return {"tcp_pose": {"min": pose_low, "max": pose_high, "mean": (pose_low + pose_high) / 2,
                         "std": torch.ones(2, 7)}}  # fmt: skip


def sampled(model: KStarDiffuser) -> torch.Tensor:
    observation = policy_batch(seed=1)["observation"]
    with torch.no_grad():
        return model.sample(observation, 3, "ddim", torch.Generator().manual_seed(0))[0]


def test_a_saved_policy_reloads_with_the_same_weights_statistics_and_samples(tmp_path):
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(**SMALL), statistics=statistics()).eval()
    folder = model.save_pretrained(tmp_path / "policy")
    assert sorted(p.name for p in folder.iterdir()) == [
        "config.json",
        "model.safetensors",
        "statistics.json",
    ]
    assert json.loads((folder / "config.json").read_text())["model"]["denoiser_hidden"] == 32
    loaded = KStarDiffuser.from_pretrained(folder)
    assert loaded.config == model.config and not loaded.training
    state, again = model.state_dict(), loaded.state_dict()
    assert state.keys() == again.keys()
    for key in state:
        torch.testing.assert_close(again[key], state[key], rtol=0, atol=0, msg=key)
    torch.testing.assert_close(sampled(loaded), sampled(model), rtol=0, atol=0)
    # load_policy takes the folder as well as a checkpoint file
    torch.testing.assert_close(sampled(load_policy(folder)), sampled(model), rtol=0, atol=0)
    # the training statistics travel with it (the normaliser is rebuilt from them)
    for name, value in statistics()["tcp_pose"].items():
        torch.testing.assert_close(loaded.statistics["tcp_pose"][name], value, msg=name)


def test_cached_instruction_features_travel_without_the_text_model(tmp_path, tiny_clip):
    config = KStarConfig.cpu(use_language=True, text_model=tiny_clip, text_dim=TEXT_DIM, **SMALL)
    model = KStarDiffuser(config, instruction="Lift the ball.")
    feature = model.instruction_feature("Lift the ball.")
    folder = model.save_pretrained(tmp_path / "policy")
    assert set(load_file(str(folder / "instructions.safetensors"))) == {"Lift the ball."}
    # the text model is gone: the cached feature is all that sampling needs
    moved = json.loads((folder / "config.json").read_text())
    moved["model"]["text_model"] = str(tmp_path / "no-such-text-model")
    (folder / "config.json").write_text(json.dumps(moved))
    loaded = KStarDiffuser.from_pretrained(folder)
    assert loaded.text_encoder is None
    torch.testing.assert_close(loaded.instruction_feature("Lift the ball."), feature)


def test_what_is_not_a_pretrained_policy_is_refused_by_name(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no pretrained policy at .*missing"):
        KStarDiffuser.from_pretrained(tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match=r"no checkpoint at .*final\.pt"):
        load_policy(tmp_path / "final.pt")  # a missing checkpoint is not looked up as a folder
    folder = KStarDiffuser(KStarConfig.cpu(**SMALL)).save_pretrained(tmp_path / "policy")
    (folder / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"model\.safetensors is missing"):
        KStarDiffuser.from_pretrained(folder)
    config = json.loads((folder / "config.json").read_text())
    config["format"] = 99
    (folder / "config.json").write_text(json.dumps(config))
    KStarDiffuser(KStarConfig.cpu(**SMALL)).save_pretrained(tmp_path / "other")
    (folder / "model.safetensors").write_bytes(
        (tmp_path / "other" / "model.safetensors").read_bytes()
    )
    with pytest.raises(ValueError, match="format 99, expected 1"):
        KStarDiffuser.from_pretrained(folder)


def test_an_unknown_key_in_a_hand_edited_config_is_refused_by_name(tmp_path):
    folder = KStarDiffuser(KStarConfig.cpu(**SMALL)).save_pretrained(tmp_path / "policy")
    config = json.loads((folder / "config.json").read_text())
    config["model"]["denoiser_hiden"] = 64  # a typo of denoiser_hidden
    config["model"]["vision"]["layer"] = 3
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"holds no 'denoiser_hiden', 'vision\.layer'"):
        KStarDiffuser.from_pretrained(folder)


def test_a_checkpoint_holding_python_objects_is_refused_in_the_librarys_words(tmp_path):
    from kstar_rl.checkpoints import CHECKPOINT_FORMAT, load_checkpoint

    path = tmp_path / "final.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "hook": SMALL.items}, path)  # a callable
    with pytest.raises(ValueError, match=r"refused: it holds Python objects other than tensors"):
        load_checkpoint(path)
