"""Which term lambda weights: KStar's loss on a batch whose per-term values are known."""

import torch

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
