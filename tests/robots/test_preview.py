import numpy as np
import pytest

from kstar_rl.robots.preview import render_robot


def test_render_shows_the_robot(robot):
    image = render_robot(robot, width=96, height=72)
    assert image.shape == (72, 96, 3) and image.dtype == np.uint8
    # the robot and its floor make a picture, not a blank frame
    assert image.std() > 10
    moved = robot.home.copy()
    moved[0] += 1.0
    assert np.abs(render_robot(robot, moved, width=96, height=72).astype(int) - image).sum() > 0


def test_render_rejects_wrong_joint_count(panda):
    with pytest.raises(ValueError, match=r"joints must have shape \(14,\)"):
        render_robot(panda, np.zeros(3))
