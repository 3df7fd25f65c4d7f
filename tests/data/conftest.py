"""Fixtures of the data tests."""

import pytest

# LeRobot's side of test_lerobot_package.py: it runs in LeRobot's own environment
collect_ignore = ["lerobot_client.py"]


@pytest.fixture
def store_path(tmp_path):
    return str(tmp_path / "demos.zarr")
