"""Fixtures of the data tests."""

import pytest


@pytest.fixture
def store_path(tmp_path):
    return str(tmp_path / "demos.zarr")
