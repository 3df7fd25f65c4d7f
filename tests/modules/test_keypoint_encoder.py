"""The keypoint vision encoder: the spatial softmax finds a spot where it is, the encoder's
features follow an object across the image, and the policy trains and acts with it."""

from __future__ import annotations

import pytest
import torch

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss, VisionConfig
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.modules.keypoints import KeypointEncoder, SpatialSoftmax
from kstar_rl.modules.vision import VisionEncoder, vision_encoder

SMALL = dict(cameras=("front",), image_size=16, hidden=16, keypoints=4, keypoint_channels=8)


def test_spatial_softmax_returns_the_position_of_a_peak():
    """A single strong pixel at row r, column c is at x = -1 + 2c/(W-1), y = -1 + 2r/(H-1)."""
    softmax = SpatialSoftmax(9, 17)
    maps = torch.zeros(2, 1, 9, 17)
    maps[0, 0, 2, 12] = 50.0
    maps[1, 0, 8, 0] = 50.0
    points = softmax(maps)[:, 0]
    torch.testing.assert_close(points, torch.tensor([[0.5, -0.5], [-1.0, 1.0]]), atol=1e-4, rtol=0)
    flat = softmax(torch.zeros(1, 1, 9, 17))[0, 0]  # no peak: the image centre
    torch.testing.assert_close(flat, torch.zeros(2), atol=1e-6, rtol=0)


def test_keypoints_follow_an_object_across_the_image():
    """With the feature maps answering to one colour, a red square moved right and down moves
    the keypoint right and down by about the same fraction of the image."""
    config = VisionConfig(**{**SMALL, "image_size": 32, "use_depth": False, "use_points": False})
    encoder = KeypointEncoder(config, torch.zeros(2, 3)).eval()
    with torch.no_grad():
        for conv in encoder.features:
            if isinstance(conv, torch.nn.Conv2d):
                conv.weight.zero_()
                conv.bias.zero_()
        encoder.features[0].weight[:, 0, 2, 2] = 1.0  # red channel, centre tap
        encoder.features[2].weight[:, :, 1, 1] = torch.eye(8)
        encoder.features[4].weight[:, :, 1, 1] = torch.eye(8)
        encoder.features[6].weight[:, :, 0, 0] = 20.0 * torch.ones(4, 8) / 8
    positions = []
    for row, col in ((4, 4), (20, 24)):
        image = torch.zeros(1, 32, 32, 3, dtype=torch.uint8)
        image[0, row : row + 4, col : col + 4, 0] = 255
        positions.append(encoder.keypoints({"front": image})[0, 0, 0])
    moved = positions[1] - positions[0]
    torch.testing.assert_close(moved, torch.tensor([20 / 31 * 2, 16 / 31 * 2]), atol=0.1, rtol=0)


def test_the_policy_trains_and_acts_with_the_keypoint_encoder():
    vision = VisionConfig(**{**SMALL, "cameras": ("front", "overhead"), "encoder": "keypoints"})
    config = KStarConfig.image_cpu(vision=vision)
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    assert isinstance(model.vision, KeypointEncoder)
    batch = policy_batch(batch=2, cameras=("front", "overhead"), image_size=16)
    losses = KStarDiffuserLoss(model)(batch)
    (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
    assert model.vision.features[0].weight.grad.abs().sum() > 0
    assert KStarActor(model)(batch.select("observation"))["action"].shape == (2, 16)
    with pytest.raises(ValueError, match="rgb 'front' must be"):
        KStarActor(model)(policy_batch(batch=2, cameras=("front", "overhead"), image_size=32))


def test_encoder_switch_and_its_errors():
    vit = vision_encoder(VisionConfig(**SMALL, patch_size=8), torch.zeros(2, 3))
    assert isinstance(vit, VisionEncoder)
    with pytest.raises(ValueError, match=r"vision\.encoder must be one of"):
        VisionConfig(encoder="resnet")
    with pytest.raises(ValueError, match=r"vision\.keypoints and vision\.keypoint_channels"):
        VisionConfig(keypoints=0)
    with pytest.raises(ValueError, match="even image_size"):
        KeypointEncoder(VisionConfig(**{**SMALL, "image_size": 15}), torch.zeros(2, 3))
