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
