"""Shapes for both robots and every switch; the actor's outputs; image mode; errors."""

from __future__ import annotations

import pytest
import torch

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss, VisionConfig
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.training import PRESETS

SWITCHES = [
    dict(),
    dict(use_graph=False),
    dict(use_kinematics=False),
    dict(use_graph=False, use_kinematics=False),  # DP-EE
    dict(history=0),
    dict(history=1, chunk=1),
    dict(chunk=5),
    dict(graph_encoder="gat"),
    dict(graph_encoder="sage", inter_arm_edges=True),
    dict(sampler="ddpm", inference_steps=3),
]


@pytest.mark.parametrize("robot", ["panda", "aloha"])
@pytest.mark.parametrize(
    "switches", SWITCHES, ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()) or "full"
)
def test_losses_and_actions_have_the_right_shapes(robot, switches):
    config = KStarConfig.cpu(robot=robot, **switches)
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    batch = policy_batch(robot, batch=3, history=config.history, chunk=config.chunk)
    losses = KStarDiffuserLoss(model)(batch)
    for key in ("loss_diffusion", "loss_kinematic", "diffusion_mse", "joint_mse"):
        assert losses[key].shape == () and torch.isfinite(losses[key]), key
    if not config.use_kinematics:
        assert losses["loss_kinematic"] == 0
    out = KStarActor(model)(batch.select("observation"))
    n_joints = model.robot.n_joints
    assert out["action"].shape == (3, 16)
    assert out["action_chunk"].shape == (3, config.chunk, 16)
    assert ("predicted_joint_pos" in out.keys()) == config.use_kinematics
    if config.use_kinematics:
        assert out["predicted_joint_pos"].shape == (3, config.chunk, n_joints)
    quaternions = out["action"].unflatten(-1, (2, 8))[..., 3:7]
    torch.testing.assert_close(quaternions.norm(dim=-1), torch.ones(3, 2))
    assert (quaternions[..., 0] >= 0).all()


def test_unbatched_and_multi_dim_batches():
    model = KStarDiffuser(KStarConfig.cpu())
    actor = KStarActor(model)
    single = policy_batch(batch=1).select("observation")[0]
    assert actor(single.clone())["action"].shape == (16,)
    grid = torch.stack([policy_batch(batch=2, seed=s).select("observation") for s in (1, 2)])
    assert actor(grid)["action_chunk"].shape == (2, 2, 2, 16)


def test_image_mode_with_depth_and_point_channels():
    vision = VisionConfig(cameras=("front", "overhead"), image_size=32, patch_size=16, layers=2)
    config = KStarConfig.cpu(observation_mode="image", vision=vision)
    model = KStarDiffuser(config)
    batch = policy_batch(batch=2, cameras=("front", "overhead"))
    losses = KStarDiffuserLoss(model)(batch)
    (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
    assert model.vision.patchify.weight.grad.abs().sum() > 0
    assert model.vision.channels == 7  # RGB + depth + xyz
    assert KStarActor(model)(batch.select("observation"))["action"].shape == (2, 16)
    with pytest.raises(ValueError, match="rgb 'front' must be"):
        KStarActor(model)(policy_batch(batch=2, cameras=("front", "overhead"), image_size=48))


def test_malformed_batches_name_the_key():
    model = KStarDiffuser(KStarConfig.cpu())
    loss = KStarDiffuserLoss(model)
    batch = policy_batch()
    missing = batch.clone()
    del missing["observation", "tcp_pose"]
    with pytest.raises(KeyError, match=r"\('observation', 'tcp_pose'\)"):
        loss(missing)
    aloha = policy_batch("aloha")
    with pytest.raises(ValueError, match=r"\('observation', 'joint_pos'\) must be \[B, 3, 14\]"):
        loss(aloha)
    nan = batch.clone()
    nan["observation", "gripper"][0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match=r"\('observation', 'gripper'\) holds NaN"):
        loss(nan)
    short = batch.clone()
    short["action"] = short["action"][..., :14]
    with pytest.raises(ValueError, match=r"'action' must be \[B, 2, 16\]"):
        loss(short)
    no_joints = batch.exclude("target_joint_pos")
    with pytest.raises(KeyError, match="target_joint_pos"):
        loss(no_joints)


def test_loss_keys_are_configurable_like_torchrl_losses():
    model = KStarDiffuser(KStarConfig.cpu())
    loss = KStarDiffuserLoss(model)
    loss.set_keys(action="expert_keyframes", target_joint_pos="expert_joints")
    batch = policy_batch()
    batch.rename_key_("action", "expert_keyframes")
    batch.rename_key_("target_joint_pos", "expert_joints")
    assert torch.isfinite(loss(batch)["loss_diffusion"])
    assert "expert_keyframes" in loss.in_keys
    with pytest.raises(ValueError, match="loss_lambda must be in"):
        KStarDiffuserLoss(model, loss_lambda=1.5)


def test_config_validation():
    with pytest.raises(ValueError, match="graph_encoder must be one of"):
        KStarConfig.cpu(graph_encoder="mpnn")
    with pytest.raises(ValueError, match="inference_steps must be in"):
        KStarConfig.cpu(inference_steps=0)
    with pytest.raises(ValueError, match="prediction_type must be one of"):
        KStarConfig.cpu(prediction_type="v_prediction")
    assert KStarConfig.paper().prediction_type == "epsilon"  # method §5: noise prediction
    dp = KStarConfig.cpu().dp_ee()
    assert not dp.use_graph and not dp.use_kinematics and not dp.joint_state
    ablation = KStarConfig.cpu().without_graph_and_kinematics()
    assert not ablation.use_graph and not ablation.use_kinematics and ablation.joint_state
    paper = KStarConfig.paper()
    assert (paper.vision.patch_size, paper.vision.hidden, paper.vision.layers) == (16, 64, 6)
    assert (paper.graph_layers, paper.graph_hidden, paper.film_layers) == (4, 128, 3)
    assert paper.loss_lambda == 0.9
    table_d = PRESETS["paper"]  # the optimiser's values live with the training settings
    assert (table_d.lr, table_d.weight_decay, table_d.batch_size) == (2e-4, 1e-6, 64)
    assert (table_d.warmup_steps, table_d.steps) == (5000, 150_000)
    assert PRESETS["paper"].model() == paper


def test_what_each_preset_observes():
    """Object poses only where asked for; image presets read grippers and TCP poses beside the
    cameras, never object poses; the joints only for the graph and the kinematic module."""
    low_dim = KStarConfig.cpu().observation
    assert low_dim.state == ("joint_pos", "gripper", "tcp_pose", "object_state")
    assert not low_dim.cameras
    assert KStarConfig.cpu(object_poses=False).observation.state == (
        "joint_pos",
        "gripper",
        "tcp_pose",
    )
    for image in (KStarConfig.image_cpu(), KStarConfig.paper()):
        seen = image.observation
        assert seen.state == ("gripper", "tcp_pose") and seen.joints
        assert seen.cameras == image.vision.cameras and seen.depth
        assert "object_state" not in seen.low_dim_keys
    assert KStarConfig.paper().observation.points and KStarConfig.paper().observation.instruction
    small = KStarConfig.image_cpu().observation
    assert (small.image_size, small.points, len(small.cameras)) == (64, False, 2)
    assert KStarConfig.image_cpu().dp_ee().observation.low_dim_keys == ("gripper", "tcp_pose")
    # the paper's DP-EE never sees a joint angle; the component ablation still does (low-dim)
    assert KStarConfig.cpu().dp_ee().observation.low_dim_keys == (
        "gripper",
        "tcp_pose",
        "object_state",
    )
    assert "joint_pos" in KStarConfig.cpu().without_graph_and_kinematics().observation.state


def test_paper_dp_ee_trains_and_acts_without_joint_angles():
    model = KStarDiffuser(KStarConfig.cpu().dp_ee())
    batch = policy_batch()
    del batch["observation", "joint_pos"]  # nothing may read it
    losses = KStarDiffuserLoss(model)(batch)
    assert torch.isfinite(losses["loss_diffusion"]) and float(losses["loss_kinematic"]) == 0
    assert KStarActor(model)(batch.select("observation"))["action"].shape == (4, 16)
    assert ("observation", "joint_pos") not in KStarActor(model).in_keys


def test_commanded_positions_past_the_reached_ones_are_not_clipped():
    """The codec's position range covers the stored commands as well as the reached TCP poses:
    a command 8 cm past every reached pose survives encode -> clamp to [-1, 1] -> decode."""
    tcp = torch.tensor([[0.0, -0.4, 0.8, 0, 0, 0, 0], [0.0, -0.4, 0.8, 0, 0, 0, 0]])
    statistics = {"tcp_pose": {"min": tcp, "max": tcp + torch.tensor([0.2, 0.6, 0.4, 1, 1, 1, 1])}}
    command = torch.zeros(16)
    command[[0, 1, 2, 3, 8, 9, 10, 11]] = torch.tensor([0.1, 0.28, 1.0, 1.0, 0.1, 0.28, 1.0, 1.0])
    command_low, command_high = command.clone(), command.clone()
    command_low[[1, 9]] = -0.3
    statistics["action"] = {"min": command_low, "max": command_high}
    for stats, survives in ((statistics, True), ({"tcp_pose": statistics["tcp_pose"]}, False)):
        model = KStarDiffuser(KStarConfig.cpu(), statistics=stats)
        decoded = model.codec.decode(model.codec.encode(command).clamp(-1, 1))
        assert torch.allclose(decoded[[1, 9]], command[[1, 9]], atol=1e-5) == survives


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
def test_the_diffusion_loss_regresses_what_the_prediction_type_names(prediction_type):
    """The loss is the MSE to the noise (epsilon) or to the encoded clean chunk (sample): a
    denoiser that outputs exactly that target has zero diffusion loss."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(prediction_type=prediction_type))
    batch = policy_batch()
    clean = model.codec.encode(batch["action"].float())
    _, noise, _ = model.diffusion.add_noise(clean, torch.Generator().manual_seed(5))
    wanted = noise if prediction_type == "epsilon" else clean
    model.denoiser.forward = lambda *args: wanted
    losses = model.losses(batch, generator=torch.Generator().manual_seed(5))
    assert float(losses["diffusion_mse"]) < 1e-10


def test_random_shift_jitters_training_views_only():
    """Each training view moves by at most ``shift`` pixels (its content kept, edges repeated);
    in eval mode the encoder sees the frames as rendered."""
    from kstar_rl.modules.vision_input import random_shift

    torch.manual_seed(0)
    image = torch.zeros(64, 1, 12, 12)
    image[:, :, 6, 6] = 1.0  # one bright pixel per image
    shifted = random_shift(image, 2)
    rows, cols = (shifted[:, 0] == 1).nonzero()[:, 1:].T
    assert shifted.shape == image.shape and len(rows) == 64
    assert rows.min() >= 4 and rows.max() <= 8 and cols.min() >= 4 and cols.max() <= 8
    assert len(set(zip(rows.tolist(), cols.tolist(), strict=True))) > 10  # offsets do vary
    config = KStarConfig.image_cpu(vision=VisionConfig(cameras=("front",), image_size=16,
                                   patch_size=8, layers=1, heads=2, mlp=16, hidden=16,
                                   use_points=False, shift=3, dropout=0.0))  # fmt: skip
    model = KStarDiffuser(config).eval()
    batch = policy_batch(cameras=("front",), image_size=16).get("observation")
    first, second = (model.condition(batch).features for _ in range(2))
    torch.testing.assert_close(first, second)
    model.train()
    assert not torch.allclose(model.condition(batch).features, model.condition(batch).features)


# a value other than every preset's for each field that `KStarConfig.inert` may name
OTHER_VALUES = dict(
    joint_state=False,
    vision=VisionConfig(cameras=("overhead",), image_size=32, patch_size=8, hidden=32, layers=1),
    graph_encoder="gat",
    graph_layers=2,
    graph_hidden=32,
    inter_arm_edges=True,
    joint_head_hidden=64,
)


def _network(config: KStarConfig) -> tuple:
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    weights = {k: v.clone() for k, v in model.state_dict().items()}
    return config.observation, weights


def _same_network(a: tuple, b: tuple) -> bool:
    (seen_a, weights_a), (seen_b, weights_b) = a, b
    return (
        seen_a == seen_b
        and weights_a.keys() == weights_b.keys()
        and all(
            weights_a[k].shape == weights_b[k].shape and torch.equal(weights_a[k], weights_b[k])
            for k in weights_a
        )
    )


@pytest.mark.parametrize("preset", ["cpu", "image_cpu"])
@pytest.mark.parametrize(
    "switches",
    [
        dict(),
        dict(use_graph=False),
        dict(use_kinematics=False),
        dict(use_graph=False, use_kinematics=False),
    ],
    ids=lambda s: ",".join(f"{k}={v}" for k, v in s.items()) or "full",
)
def test_inert_fields_change_nothing_and_the_others_do(preset, switches):
    """What `inert` names leaves the built network and its observation as they were (so
    reproduce may treat the two configs as one cell); every other listed field changes them."""
    config = getattr(KStarConfig, preset)(**switches)
    reference = _network(config)
    for field, value in OTHER_VALUES.items():
        same = _same_network(reference, _network(config.replace(**{field: value})))
        assert same == (field in config.inert), (field, config.inert)
