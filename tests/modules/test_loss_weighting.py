"""Which term lambda weights: KStar's loss on a batch whose per-term values are known."""

import pytest
import torch

from kstar_rl.keys import ACTION_IS_PAD, TARGET_JOINT_POS
from kstar_rl.modules import KStarConfig, KStarDiffuser, KStarDiffuserLoss
from kstar_rl.modules.example_batch import policy_batch


def test_lambda_weights_the_diffusion_term_and_one_minus_lambda_the_joint_term(monkeypatch):
    model = KStarDiffuser(KStarConfig.cpu())
    known = {"diffusion_mse": torch.tensor(2.0), "joint_mse": torch.tensor(3.0)}
    monkeypatch.setattr(model, "losses", lambda batch, generator, reduction: dict(known))
    assert model.config.loss_lambda == 0.9  # the paper's lambda (Table D)
    losses = KStarDiffuserLoss(model)(policy_batch())
    torch.testing.assert_close(losses["loss_diffusion"], torch.tensor(0.9 * 2.0))
    torch.testing.assert_close(losses["loss_kinematic"], torch.tensor(0.1 * 3.0))
    torch.testing.assert_close(losses["diffusion_mse"], known["diffusion_mse"])
    torch.testing.assert_close(losses["joint_mse"], known["joint_mse"])
    other = KStarDiffuserLoss(model, loss_lambda=0.25)(policy_batch())
    torch.testing.assert_close(other["loss_diffusion"], torch.tensor(0.25 * 2.0))
    torch.testing.assert_close(other["loss_kinematic"], torch.tensor(0.75 * 3.0))


def test_lambda_outside_zero_to_one_is_refused_by_name():
    model = KStarDiffuser(KStarConfig.cpu())
    for edge in (0.0, 1.0):  # both ends are lambdas: only one term, or only the other
        assert KStarDiffuserLoss(model, loss_lambda=edge).loss_lambda == edge
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match=rf"loss_lambda must be in \[0, 1\], got {bad}"):
            KStarDiffuserLoss(model, loss_lambda=bad)


def test_nested_keys_set_on_the_loss_reach_the_model(monkeypatch):
    """TorchRL's `set_keys`: the padding mask and joint target read from nested keys."""
    model = KStarDiffuser(KStarConfig.cpu())
    seen = {}

    def losses(batch, generator, reduction):
        seen.update({k: batch.get(k) for k in (ACTION_IS_PAD, TARGET_JOINT_POS) if k in batch})
        return {"diffusion_mse": torch.tensor(1.0), "joint_mse": torch.tensor(1.0)}

    monkeypatch.setattr(model, "losses", losses)
    batch = policy_batch()
    moved = batch.clone()
    moved["extra", "pad"] = moved.pop(ACTION_IS_PAD)
    moved["extra", "joints"] = moved.pop(TARGET_JOINT_POS)
    loss = KStarDiffuserLoss(model)
    loss.set_keys(action_is_pad=("extra", "pad"), target_joint_pos=("extra", "joints"))
    loss(moved)
    torch.testing.assert_close(seen[ACTION_IS_PAD], batch[ACTION_IS_PAD])
    torch.testing.assert_close(seen[TARGET_JOINT_POS], batch[TARGET_JOINT_POS])
