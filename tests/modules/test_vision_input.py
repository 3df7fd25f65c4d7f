"""What the vision encoders read: channels in their ranges, far-plane depth clipped on request."""

from __future__ import annotations

import pytest
import torch

from kstar_rl.modules import VisionConfig
from kstar_rl.modules.vision_input import stack_views


def test_views_stack_rgb_and_depth_and_clip_the_far_plane():
    rgb = {"front": torch.full((2, 4, 4, 3), 255, dtype=torch.uint8)}
    depth = {"front": torch.tensor([0.5, 82.85]).repeat(2, 8).reshape(2, 4, 4)}
    raw = VisionConfig(cameras=("front",), image_size=4, use_points=False)
    x = stack_views(raw, torch.zeros(2, 3), rgb, depth)
    assert x.shape == (2, 1, 4, 4, 4)
    assert torch.all(x[:, :, :3] == 1.0)  # RGB 255 -> 1
    assert x[:, :, 3].max() == pytest.approx(82.85)  # raw metres: the background's far plane
    clipped = VisionConfig(cameras=("front",), image_size=4, use_points=False, max_depth=2.0)
    y = stack_views(clipped, torch.zeros(2, 3), rgb, depth)
    assert y[:, :, 3].max() == 2.0 and y[:, :, 3].min() == pytest.approx(0.5)
    with pytest.raises(ValueError, match=r"vision\.max_depth must be > 0"):
        VisionConfig(max_depth=0.0)
    with pytest.raises(KeyError, match="no depth image of 'front'"):
        stack_views(clipped, torch.zeros(2, 3), rgb)
