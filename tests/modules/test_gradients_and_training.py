"""Where the gradients go, EMA, and a tiny dataset overfitted deterministically on CPU."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss, make_ema
from kstar_rl.modules.ema import WARMUP_POWER, ema_decay_at
from kstar_rl.modules.example_batch import policy_batch


def _grad_norm(module: torch.nn.Module) -> float:
    return sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)


def test_diffusion_loss_reaches_the_joint_head_through_the_fk_poses():
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu())
    losses = KStarDiffuserLoss(model)(policy_batch())
    losses["loss_diffusion"].backward()
    assert _grad_norm(model.kinematic_head) > 0
    # and only through H_R: with the pose feature detached, the head gets nothing
    model.zero_grad()
    original = model.kinematic_head.forward

    def detached(feature):
        joints, pose = original(feature)
        return joints, pose.detach()

    model.kinematic_head.forward = detached
    KStarDiffuserLoss(model)(policy_batch())["loss_diffusion"].backward()
    assert _grad_norm(model.kinematic_head) == 0


def test_lambda_one_gives_the_joint_head_no_kinematic_gradient():
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu())
    losses = KStarDiffuserLoss(model, loss_lambda=1.0)(policy_batch())
    assert losses["joint_mse"] > 0 and losses["loss_kinematic"] == 0
    losses["loss_kinematic"].backward()
    assert _grad_norm(model.kinematic_head) == 0
    model.zero_grad()
    KStarDiffuserLoss(model, loss_lambda=0.5)(policy_batch())["loss_kinematic"].backward()
    assert _grad_norm(model.kinematic_head) > 0


def test_ema_follows_the_model():
    model = KStarDiffuser(KStarConfig.cpu())
    ema = make_ema(model, decay=0.5, warmup_power=None)
    ema.update_parameters(model)  # the first update copies
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    ema.update_parameters(model)
    first = next(model.parameters())
    averaged = next(ema.module.parameters())
    assert torch.allclose(averaged, first - 0.5)  # halfway between the copy and the model


def test_ema_warmup_forgets_the_initial_weights():
    """With the warm-up, the initial weights' share after n updates falls like n ** -0.75
    instead of 0.999 ** n: after 3000 updates it is under 1% (a fixed decay keeps 5%)."""
    assert ema_decay_at(1, 0.999) < 0.5 and ema_decay_at(100_000, 0.999) == 0.999
    model = nn.Linear(1, 1, bias=False)
    for warmup, most in ((WARMUP_POWER, 0.01), (None, 0.06)):
        with torch.no_grad():
            model.weight.fill_(1.0)
        ema = make_ema(model, decay=0.999, warmup_power=warmup)
        ema.update_parameters(model)
        with torch.no_grad():
            model.weight.fill_(0.0)
        for _ in range(3000):
            ema.update_parameters(model)
        share = float(ema.module.weight)
        assert share < most and (warmup is not None or share > 0.04), (warmup, share)


def _statistics(batch) -> dict:
    """min/max of the batch's observations and actions, as `ZarrStorage.statistics()` gives."""
    observation = batch["observation"]
    stats = {}
    for key in ("joint_pos", "gripper", "object_state"):
        flat = observation[key].flatten(0, 1)
        stats[key] = {"min": flat.min(0).values, "max": flat.max(0).values}
    poses = torch.cat(
        [
            observation["tcp_pose"].flatten(0, 1),
            batch["action"].unflatten(-1, (2, 8))[..., :7].flatten(0, 1),
        ]
    )
    stats["tcp_pose"] = {"min": poses.min(0).values, "max": poses.max(0).values}
    return stats


def test_overfits_a_tiny_dataset_and_samples_approach_the_targets():
    """Four windows, repeated to a batch of 64 (fresh noise and steps each time), 400 steps."""
    torch.manual_seed(0)
    config = KStarConfig.cpu(
        denoiser_hidden=128,
        state_hidden=128,
        fusion_hidden=128,
        joint_head_hidden=128,
        graph_hidden=32,
    )
    batch = policy_batch(batch=4, seed=3)
    model = KStarDiffuser(config, statistics=_statistics(batch))
    loss_fn = KStarDiffuserLoss(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    generator = torch.Generator().manual_seed(0)
    repeated = torch.cat([batch] * 16)
    target = batch["action"].unflatten(-1, (2, 8))

    def position_error() -> torch.Tensor:
        model.eval()
        out = KStarActor(model, steps=10, sampler="ddim")(batch.select("observation").clone())
        model.train()
        predicted = out["action_chunk"].unflatten(-1, (2, 8))
        return (predicted[..., :3] - target[..., :3]).norm(dim=-1), predicted, out

    untrained, _, _ = position_error()
    history = []
    for _ in range(400):
        losses = loss_fn(repeated, generator=generator)
        total = losses["loss_diffusion"] + losses["loss_kinematic"]
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        history.append(float(total))
    first, last = sum(history[:20]) / 20, sum(history[-20:]) / 20
    assert last < first / 10, (first, last)
    trained, predicted, out = position_error()
    # the four targets lie ~0.2 m apart: the samples must pick out their own one
    spread = torch.cdist(target[:, 0, 0, :3], target[:, 0, 0, :3]).sum() / 12
    assert trained.median() < untrained.median() / 4, (untrained, trained)
    assert trained.median() < 0.35 * spread, (trained, spread)
    assert (predicted[..., 7].round() == target[..., 7]).float().mean() >= 0.75  # chance: 0.5
    joint_error = (out["predicted_joint_pos"] - batch["target_joint_pos"]).abs().mean()
    assert joint_error < 0.05, joint_error


def test_loss_reductions_and_selected_out_keys():
    """TorchRL's loss conventions: ``reduction`` ("none" per sample, "sum", "mean" weighted by
    unpadded keyframes) and ``select_out_keys``."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(denoiser_hidden=32, state_hidden=32, fusion_hidden=32))
    batch = policy_batch(batch=4, chunk=2)
    batch["action_is_pad"][0, 1] = True  # sample 0 has one unpadded keyframe, the others two
    values = {
        reduction: KStarDiffuserLoss(model, reduction=reduction)(
            batch, generator=torch.Generator().manual_seed(0)
        )
        for reduction in ("none", "sum", "mean")
    }
    for key in ("loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse"):
        per_sample, total, mean = (values[r][key] for r in ("none", "sum", "mean"))
        assert per_sample.shape == (4,) and total.shape == mean.shape == ()
        torch.testing.assert_close(total, per_sample.sum())
        weights = torch.tensor([1.0, 2.0, 2.0, 2.0])  # unpadded keyframes per sample
        torch.testing.assert_close(mean, (per_sample * weights).sum() / weights.sum())
    with pytest.raises(ValueError, match="reduction must be one of"):
        KStarDiffuserLoss(model, reduction="avg")
    selected = KStarDiffuserLoss(model).select_out_keys("loss_diffusion", "loss_kinematic")
    assert selected.out_keys == ["loss_diffusion", "loss_kinematic"]
    out = selected(batch)
    assert set(out.keys()) == {"loss_diffusion", "loss_kinematic"}


def test_the_joint_head_spans_the_limits_in_the_direction_of_its_output():
    """The head's squashing: output 0 is the middle of each joint's range, a large positive
    output its upper limit, a large negative one its lower limit."""
    model = KStarDiffuser(KStarConfig.cpu())
    head = model.kinematic_head
    low, high = (torch.as_tensor(x, dtype=torch.float32) for x in model.robot.joint_limits.T)
    feature = torch.zeros(1, head.net[0].in_features)
    last = head.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        for bias, expected in ((0.0, (low + high) / 2), (30.0, high), (-30.0, low)):
            last.bias.fill_(bias)
            joints, _ = head(feature)
            torch.testing.assert_close(joints[0, 0], expected)


def test_a_fresh_joint_head_starts_near_the_middle_of_the_ranges():
    """The head's last layer starts scaled down, so before training every predicted joint is
    within 5% of its half-range from the middle (a unit-scale start spreads them to ~20%)."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu())
    head = model.kinematic_head
    with torch.no_grad():
        joints = model.condition(policy_batch(batch=32, seed=1)["observation"]).joints
    offset = ((joints - head.joint_middle) / head.joint_half_range).abs()
    assert offset.max() < 0.05
