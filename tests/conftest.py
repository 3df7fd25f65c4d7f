"""Shared fixtures: robots are built once per session (they are read-only)."""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from kstar_rl.robots import make_robot

ROBOT_NAMES = ("panda", "aloha")


@pytest.fixture(scope="session", params=ROBOT_NAMES)
def robot(request):
    return make_robot(request.param)


@pytest.fixture(scope="session")
def panda():
    return make_robot("panda")


@pytest.fixture(scope="session")
def aloha():
    return make_robot("aloha")


@pytest.fixture(scope="session")
def tiny_clip(tmp_path_factory):
    """A local folder holding a tiny random CLIP text model (no download)."""
    from tiny_clip import save_tiny_clip

    return save_tiny_clip(tmp_path_factory.mktemp("tiny-clip"))


@pytest.fixture(scope="session")
def image_lift_ball_store(tmp_path_factory):
    """Two lift_ball demonstrations recorded as the 16 px image policy observes them (read
    only: the image-path and LeRobot tests share it)."""
    from tiny_image import tiny_image_observation

    from kstar_rl.data.collection import CollectionConfig, collect

    path = str(tmp_path_factory.mktemp("image-lift-ball") / "lift_ball.zarr")
    collect(path, CollectionConfig.for_policy("lift_ball", 2, tiny_image_observation()))
    return path


# MuJoCo writes warnings (e.g. attaching a model with uncompiled keyframes) to MUJOCO_LOG.TXT in
# the working directory; a suite run that leaves one behind fails.
_MUJOCO_LOG = "MUJOCO_LOG.TXT"
_logs_before: set[str] = set()


def _mujoco_logs() -> set[str]:
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    return {
        p
        for p in (os.path.join(os.getcwd(), _MUJOCO_LOG), os.path.join(root, _MUJOCO_LOG))
        if os.path.exists(p)
    }


def pytest_sessionstart(session):
    _logs_before.update(_mujoco_logs())


def pytest_sessionfinish(session, exitstatus):
    written = _mujoco_logs() - _logs_before
    if written:
        with open(sorted(written)[0]) as log:
            print(f"\nMuJoCo wrote {sorted(written)} during the tests:\n{log.read()[-2000:]}")
        session.exitstatus = 1
