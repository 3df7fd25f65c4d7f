"""The action codec on rotations whose 6-D form is known by hand (columns of R)."""

from __future__ import annotations

import math

import pytest
import torch

from kstar_rl.modules.action_codec import ActionCodec

S = math.sqrt(0.5)
# (w, x, y, z) quaternion -> the first two columns of its rotation matrix, column after column
KNOWN = [
    ((1.0, 0.0, 0.0, 0.0), (1, 0, 0, 0, 1, 0)),  # identity
    ((S, 0.0, 0.0, S), (0, 1, 0, -1, 0, 0)),  # +90 deg about z: x -> y, y -> -x
    ((0.0, 1.0, 0.0, 0.0), (1, 0, 0, 0, -1, 0)),  # 180 deg about x
    ((S, 0.0, S, 0.0), (0, 0, -1, 0, 1, 0)),  # +90 deg about y: x -> -z
]


@pytest.mark.parametrize("quaternion, six_d", KNOWN)
def test_known_rotations_encode_to_their_columns_and_decode_back(quaternion, six_d):
    codec = ActionCodec(torch.tensor([[0.0, -1.0, 0.5]] * 2), torch.tensor([[1.0, 1.0, 1.5]] * 2))
    position = torch.tensor([0.5, 0.0, 1.0])  # the middle of the bounds: encodes to 0
    arm = torch.cat([position, torch.tensor(quaternion), torch.tensor([1.0])])
    action = torch.cat([arm, arm]).unsqueeze(0)
    encoded = codec.encode(action).reshape(2, 10)
    torch.testing.assert_close(encoded[:, :3], torch.zeros(2, 3))
    torch.testing.assert_close(encoded[:, 3:9], torch.tensor([six_d] * 2, dtype=torch.float32))
    torch.testing.assert_close(encoded[:, 9], torch.ones(2))
    decoded = codec.decode(encoded.reshape(1, 20)).reshape(2, 8)
    expected = torch.tensor(quaternion) * (1 if quaternion[0] >= 0 else -1)
    torch.testing.assert_close(decoded[:, :3], position.expand(2, 3))
    torch.testing.assert_close(decoded[:, 3:7], expected.expand(2, 4), atol=1e-6, rtol=0)
