"""The Diffusion Policy baseline: its network as Diffusion Policy builds it, and the library's
training, checkpoints, pretrained folders and closed-loop evaluation around it (tiny scale)."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from tiny_image import TINY_IMAGE_SIZE, tiny_image_settings

from kstar_rl.checkpoints import load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarActor, KStarConfig
from kstar_rl.modules.baselines import (
    DiffusionPolicy,
    DiffusionPolicyConfig,
    DiffusionPolicyLoss,
    DPVisionConfig,
)
from kstar_rl.modules.baselines.conditional_unet1d import ConditionalUnet1D
from kstar_rl.modules.baselines.resnet_encoder import RgbEncoder
from kstar_rl.modules.policies import config_from_dict
from kstar_rl.training import TrainSettings, train

TINY_UNET = {"down_dims": (32, 64), "step_embedding": 16, "n_groups": 8, "min_horizon": 4}
POSE = torch.tensor([0.3, 0.3, 1.0, 0.0, 1.0, 0.0, 0.0])


def low_dim_batch(batch: int, config: DiffusionPolicyConfig, generator=None) -> TensorDict:
    t, m = config.timesteps, config.chunk
    noise = lambda *s: 0.02 * torch.randn(*s, generator=generator)  # noqa: E731
    action = torch.cat([POSE, torch.ones(1)]).repeat(2)
    return TensorDict(
        {
            "observation": TensorDict(
                {
                    "gripper": torch.ones(batch, t, 2),
                    "tcp_pose": POSE.expand(batch, t, 2, 7) + noise(batch, t, 2, 7),
                    "object_state": POSE.expand(batch, t, 1, 7) + noise(batch, t, 1, 7),
                },
                batch_size=[batch],
            ),
            "action": action.expand(batch, m, 16) + noise(batch, m, 16),
        },
        batch_size=[batch],
    )


def test_unet_keeps_the_horizon_and_refuses_one_it_cannot_halve():
    unet = ConditionalUnet1D(20, 12, step_embedding=16, down_dims=(16, 32, 64), n_groups=4)
    x = torch.randn(3, 4, 20)
    out = unet(x, torch.tensor([0, 5, 99]), torch.randn(3, 12))
    assert out.shape == x.shape
    # three levels: two halvings each way (DP's down and up paths), so 4 fits and 6 does not
    assert sum(isinstance(m, torch.nn.Conv1d) and m.stride == (2,) for m in unet.modules()) == 2
    assert sum(isinstance(m, torch.nn.ConvTranspose1d) for m in unet.modules()) == 2
    with pytest.raises(ValueError, match="multiple of 4"):
        unet(torch.randn(3, 6, 20), torch.tensor([0, 1, 2]), torch.randn(3, 12))


def test_the_condition_modulates_every_residual_block():
    """FiLM: a different observation feature changes the output at a fixed input and step."""
    unet = ConditionalUnet1D(10, 8, step_embedding=16, down_dims=(16, 32), n_groups=4)
    x, step = torch.randn(2, 2, 10), torch.tensor([3, 3])
    cond = torch.randn(1, 8).expand(2, 8).clone()
    cond[1] += 1.0
    out = unet(x.expand(2, 2, 10).clone()[:1].expand(2, 2, 10), step, cond)
    assert not torch.allclose(out[0], out[1])


def test_resnet_encoder_is_resnet18_with_groupnorm_and_crops_only_in_training():
    encoder = RgbEncoder(DPVisionConfig(image_size=64, width=16, crop_ratio=0.9))
    norms = [m for m in encoder.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in encoder.modules())
    assert all(n.num_channels // n.num_groups == 16 for n in norms)
    convs = [m for m in encoder.trunk.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 1 + 16 + 3  # stem, 8 basic blocks of two, 3 projection shortcuts
    images = torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8)
    assert encoder.crop == 58
    encoder.eval()
    assert torch.equal(encoder(images), encoder(images))  # the centre crop: deterministic
    encoder.train()
    torch.manual_seed(0)
    first = encoder.cropped(images.permute(0, 3, 1, 2).float())
    second = encoder.cropped(images.permute(0, 3, 1, 2).float())
    assert first.shape == (2, 3, 58, 58) and not torch.equal(first, second)


def test_dp_reads_no_joint_angle_and_its_chunk_is_padded_to_the_horizon():
    config = DiffusionPolicyConfig.cpu(**TINY_UNET)
    assert config.observation.low_dim_keys == ("gripper", "tcp_pose", "object_state")
    assert config.history == 1 and config.timesteps == 2  # Diffusion Policy's n_obs_steps
    assert DiffusionPolicyConfig.paper().down_dims == (512, 1024, 2048)
    # the paper's six views, as KStar's paper preset reads them
    assert DiffusionPolicyConfig.paper().observation.cameras == KStarConfig.paper().vision.cameras
    assert (
        DiffusionPolicyConfig.paper().sampler,
        DiffusionPolicyConfig.paper().inference_steps,
    ) == (
        "ddpm",
        100,
    )
    assert DiffusionPolicyConfig.cpu().horizon == 4  # three levels: a multiple of 4
    assert DiffusionPolicyConfig.cpu(min_horizon=16).horizon == 16  # Diffusion Policy's own
    assert DiffusionPolicyConfig.cpu(chunk=5, min_horizon=4).horizon == 8
    assert DiffusionPolicyConfig.cpu(min_horizon=2, down_dims=(16, 32), n_groups=8).horizon == 2
    model = DiffusionPolicy(config)  # horizon 4
    chunk = torch.arange(6.0).reshape(1, 3, 2)
    padded = model.padded(chunk[:, :2])
    assert torch.equal(padded[:, :2], chunk[:, :2])
    assert torch.equal(padded[:, 2:], chunk[:, 1:2].expand(1, 2, 2))  # the last one repeated


def fit(
    config: DiffusionPolicyConfig, steps: int, draws: int | None = None
) -> tuple[DiffusionPolicy, TensorDict, list]:
    """Adam on one batch; the diffusion noise and steps drawn afresh each step, or cycled
    through ``draws`` fixed draws."""
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    loss_fn = DiffusionPolicyLoss(model)
    batch = low_dim_batch(8, config, torch.Generator().manual_seed(1))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    history = []
    for step in range(steps):
        seed = step if draws is None else step % draws
        losses = loss_fn(batch, generator=torch.Generator().manual_seed(seed))
        optimizer.zero_grad()
        losses["loss_diffusion"].backward()
        optimizer.step()
        history.append(losses["diffusion_mse"].item())
        assert losses["loss_kinematic"].item() == 0.0
    return model.eval(), batch, history


def test_the_noise_prediction_loss_falls():
    """Diffusion Policy's own objective (the paper preset's): on a few fixed noise draws the
    predicted noise fits them."""
    _, _, history = fit(DiffusionPolicyConfig.cpu(**TINY_UNET, prediction_type="epsilon"), 100, 2)
    first, last = sum(history[:10]) / 10, sum(history[-10:]) / 10
    assert first > 0.8  # noise prediction starts near the noise's variance
    assert last < 0.3 * first


def test_a_fitted_policy_samples_its_labels_as_env_keyframes():
    config = DiffusionPolicyConfig.cpu(**TINY_UNET, prediction_type="sample")
    model, batch, _ = fit(config, 120)
    actions, joints = model.sample(batch["observation"][:3])
    assert actions.shape == (3, config.chunk, 16) and joints is None
    torch.testing.assert_close(actions[..., :3], batch["action"][:3, :, :3], atol=0.05, rtol=0)


def test_config_round_trips_through_a_checkpoint_dict():
    config = DiffusionPolicyConfig.image_cpu(vision=DPVisionConfig(zoom={"front": 2.0}))
    saved = json.loads(json.dumps(config.to_dict()))
    assert saved["policy"] == "dp"
    assert config_from_dict(saved) == DiffusionPolicyConfig.from_dict(saved) == config
    with pytest.raises(ValueError, match=r"the config is policy 'dp''s, not 'kstar'"):
        KStarConfig.from_dict(saved)


@pytest.fixture(scope="module")
def low_dim_store(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("dp-demos") / "lift_ball.zarr")
    collect(path, CollectionConfig("lift_ball", 2))
    return path


def test_low_dim_dp_trains_saves_loads_and_evaluates_in_closed_loop(low_dim_store, tmp_path):
    settings = TrainSettings(
        store=low_dim_store,
        out_dir=str(tmp_path / "run"),
        policy="dp",
        steps=3,
        batch_size=4,
        warmup_steps=1,
        log_every=1,
        progress=False,
        logger="",
        model=TINY_UNET,
    )
    result = train(settings)
    state = load_checkpoint(result["checkpoint"])
    assert json.loads(state["config"])["policy"] == "dp"
    model = load_policy(result["checkpoint"])
    assert isinstance(model, DiffusionPolicy)
    folder = DiffusionPolicy.from_pretrained(result["pretrained"])
    assert isinstance(load_policy(result["pretrained"]), DiffusionPolicy)
    for a, b in zip(model.state_dict().values(), folder.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    report = evaluate(model, "lift_ball", episodes=1, workers=1, out_dir=str(tmp_path / "eval"))
    assert len(report.episodes) == 1 and not report.episodes[0].error
    assert KStarActor(model).out_keys == ["action", "action_chunk"]


def test_image_dp_trains_on_every_frame_of_its_horizon_and_evaluates(
    image_lift_ball_store, tmp_path
):
    cameras = ("front", "overhead")
    vision = {"cameras": cameras, "image_size": TINY_IMAGE_SIZE, "width": 16}
    settings = tiny_image_settings(
        image_lift_ball_store, tmp_path / "image", {**TINY_UNET, "vision": vision}, policy="dp"
    )
    result = train(settings)
    model = load_policy(result["checkpoint"])
    assert model.config.observation_mode == "image" and tuple(model.rgb_encoders) == cameras
    seen = []
    model.rgb_encoders["front"].register_forward_hook(lambda m, a, out: seen.append(a[0].shape))
    report = evaluate(model, "lift_ball", episodes=1, workers=1, out_dir=str(tmp_path / "ev"))
    assert len(report.episodes) == 1 and not report.episodes[0].error
    assert seen and seen[0][0] == model.config.timesteps  # both frames of the horizon
    storage = ZarrStorage(image_lift_ball_store)
    assert storage.frame_shape(("rgb", "front")) == (TINY_IMAGE_SIZE, TINY_IMAGE_SIZE, 3)
