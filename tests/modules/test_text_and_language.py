"""Language: a tiny random CLIP through the real loading code; frozen, cached features."""

from __future__ import annotations

import pytest
import torch
from tiny_clip import TEXT_DIM

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss, TextEncoder
from kstar_rl.modules.example_batch import policy_batch


def test_text_encoder_loads_encodes_and_caches(tiny_clip):
    encoder = TextEncoder.load(tiny_clip)
    features = encoder.encode(["Lift the ball.", "Push the box to the red area.", "Lift the ball."])
    assert features.shape == (3, TEXT_DIM)
    torch.testing.assert_close(features[0], features[2])
    assert not torch.allclose(features[0], features[1])
    assert len(encoder._cache) == 2
    assert not any(p.requires_grad for p in encoder.model.parameters())


def test_language_conditioned_policy(tiny_clip):
    config = KStarConfig.cpu(use_language=True, text_model=tiny_clip, text_dim=TEXT_DIM)
    model = KStarDiffuser(config, instruction="Lift the ball.")
    assert not any(name.startswith("text_encoder") for name, _ in model.named_parameters())
    batch = policy_batch()
    losses = KStarDiffuserLoss(model)(batch)
    (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
    assert model.fusion.films[0].project.weight.grad.abs().sum() > 0
    per_sample = batch.clone()
    per_sample["observation", "text_features"] = torch.randn(4, TEXT_DIM)
    assert KStarActor(model)(per_sample.select("observation"))["action"].shape == (4, 16)
    state = model.state_dict()
    assert "instruction_features" in state
    torch.testing.assert_close(
        state["instruction_features"], model.text_encoder.encode(["Lift the ball."])[0]
    )


def test_missing_model_and_missing_instruction_are_clear(tiny_clip, tmp_path):
    with pytest.raises(FileNotFoundError, match="no CLIP text model at"):
        TextEncoder.load(str(tmp_path / "nothing-here"))
    model = KStarDiffuser(
        KStarConfig.cpu(use_language=True, text_model=tiny_clip, text_dim=TEXT_DIM)
    )
    with pytest.raises(KeyError, match="no instruction was set"):
        KStarDiffuserLoss(model)(policy_batch())
    with pytest.raises(ValueError, match="text_dim is 512"):
        KStarDiffuser(KStarConfig.cpu(use_language=True, text_model=tiny_clip))


def test_a_hub_name_offline_fails_fast_without_retrying_the_network(monkeypatch):
    import time

    from kstar_rl.modules import text

    monkeypatch.setattr(text, "hub_reachable", lambda: False)  # as on a machine offline
    start = time.perf_counter()
    with pytest.raises(FileNotFoundError, match="no CLIP text model at 'nobody/no-such-model'"):
        TextEncoder.load("nobody/no-such-model")
    assert time.perf_counter() - start < 30  # the cache looked up, the network never tried
    monkeypatch.undo()
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert not text.hub_reachable()  # the hub's own offline switch is honoured
