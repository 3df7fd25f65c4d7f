"""Property test of a store's metadata: any ``meta/episode_ends`` opens with its documented
meaning (docs/data.md) or is refused with a `StoreError`; nothing else."""

from __future__ import annotations

import numpy as np
import pytest
import zarr
from hypothesis import given, settings
from hypothesis import strategies as st

from kstar_rl.data.layout import StoreError
from kstar_rl.data.zarr_storage import ZarrStorage

ROWS = 40  # rows in every data array
ATTRIBUTES = {"robot": "panda", "task": "lift_ball", "control_rate": 50}


def expected_episodes(ends: np.ndarray) -> int | None:
    """The documented meaning: trailing -1 entries are never-written (ignored); the rest must
    be integers, positive, strictly increasing and within the rows. None: refused."""
    if ends.dtype.kind not in "iu":
        return None
    values = ends.astype(np.int64)
    while len(values) and values[-1] == -1:
        values = values[:-1]
    previous = np.concatenate([[0], values[:-1]])
    if np.any(values <= previous) or (len(values) and values[-1] > ROWS):
        return None
    return len(values)


def ends_arrays():
    integers = st.lists(st.integers(-3, ROWS + 3), max_size=8).map(
        lambda v: np.asarray(v, dtype=np.int64)
    )
    increasing = st.lists(st.integers(1, 12), max_size=6).map(
        lambda steps: np.cumsum(np.asarray(steps, dtype=np.int64))
    )
    with_tail = st.tuples(increasing, st.integers(0, 3)).map(
        lambda t: np.concatenate([t[0], np.full(t[1], -1, dtype=np.int64)])
    )
    floats = st.lists(st.floats(0, ROWS), min_size=1, max_size=5).map(
        lambda v: np.sort(np.asarray(v, dtype=np.float64))
    )
    return st.one_of(integers, increasing, with_tail, floats)


@pytest.fixture(scope="module")
def store():
    """One store of ROWS frames; each example replaces its meta arrays."""
    url = "memory://properties/store.zarr"
    storage = ZarrStorage(url, mode="w", attributes=ATTRIBUTES)
    storage.append_episode({"x": np.zeros((ROWS, 2), np.float32)}, keyframes=[ROWS - 1])
    return url


def set_meta(url: str, ends: np.ndarray) -> None:
    """Meta arrays consistent with ``ends`` wherever ``ends`` is valid (one keyframe per
    episode, at its last frame)."""
    meta = zarr.open_group(url, mode="a")["meta"]
    n = len(ends)
    for name, values in (
        ("episode_ends", ends),
        ("episode_seed", np.arange(n, dtype=np.int64)),
        ("keyframe_ends", np.arange(1, n + 1, dtype=np.int64)),
        ("keyframe_index", np.clip(ends.astype(np.int64) - 1, 0, ROWS)),
    ):
        del meta[name]
        meta.create_array(name, data=np.asarray(values), fill_value=-1)


@pytest.mark.parametrize("examples", [200, pytest.param(1000, marks=pytest.mark.slow)])
def test_episode_ends_open_as_documented_or_are_refused(store, examples):
    """Generated ``episode_ends`` arrays: 200 by default, 1000 in ``make test-all``."""

    @settings(max_examples=examples, deadline=None)
    @given(ends=ends_arrays())
    def opens_as_documented(ends):
        set_meta(store, ends)
        expected = expected_episodes(ends)
        try:
            storage = ZarrStorage(store)
        except StoreError:
            assert expected is None, ends
            return
        assert expected is not None, ends
        assert storage.n_episodes == expected
        assert len(storage) == (int(ends[expected - 1]) if expected else 0)

    opens_as_documented()
