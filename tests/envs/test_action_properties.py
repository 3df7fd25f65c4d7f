"""Property test of keyframe-action parsing: every input is accepted with its documented
meaning or refused with a ValueError that names it; nothing else (docs/envs.md, "Action")."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kstar_rl.envs import BimanualEnv

WIDTH = 16  # 8 numbers per arm: position, (w, x, y, z), gripper
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
NEAR = st.floats(-2.0, 2.0)


@pytest.fixture(scope="module")
def env():
    made = BimanualEnv("lift_ball")
    yield made
    made.close()


def actions():
    """Mostly well-formed keyframes with wild entries mixed in, and wrong shapes."""
    wellformed = st.lists(NEAR, min_size=WIDTH, max_size=WIDTH)
    wild = st.lists(
        st.one_of(NEAR, ANY_FLOAT, st.sampled_from([0.0, 1e308, -1e308, 1e-300])),
        min_size=WIDTH,
        max_size=WIDTH,
    )
    wrong_shape = st.lists(NEAR, min_size=0, max_size=2 * WIDTH).filter(lambda a: len(a) != WIDTH)
    return st.one_of(wellformed, wild, wrong_shape)


@settings(max_examples=1000, deadline=None)
@given(action=actions())
def test_a_keyframe_action_is_parsed_as_documented_or_refused_by_name(env, action):
    a = np.asarray(action, dtype=np.float64)
    try:
        targets, openings, clipped = env.parse_keyframe(action)
    except ValueError as error:
        message = str(error)
        if a.shape != (WIDTH,):
            assert f"action must have shape ({WIDTH},)" in message
        elif not np.all(np.isfinite(a)):
            assert "action must be finite" in message
        else:
            assert "keyframe quaternion has norm" in message
            assert any(np.linalg.norm(a[8 * k + 3 : 8 * k + 7]) < 1e-6 for k in range(2))
        return
    assert a.shape == (WIDTH,) and np.all(np.isfinite(a))
    lo, hi = env.robot.workspace
    any_clipped = False
    for k, arm in enumerate(env.robot.arm_names):
        position, quaternion = targets[arm]
        part = a[8 * k : 8 * k + 8]
        np.testing.assert_array_equal(position, np.clip(part[:3], lo, hi))
        any_clipped |= bool(np.any(position != part[:3]))
        assert abs(np.linalg.norm(quaternion) - 1.0) < 1e-12
        direction = part[3:7] / np.max(np.abs(part[3:7]))  # the same rotation, any scale
        np.testing.assert_allclose(quaternion, direction / np.linalg.norm(direction), atol=1e-12)
        assert openings[k] == (1.0 if part[7] >= 0.5 else 0.0)
    assert clipped == any_clipped
