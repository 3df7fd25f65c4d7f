"""A collection killed at every write boundary reopens, keeps its committed episodes, resumes.

The kill is simulated in-process: the local store's write and delete calls are counted, and at
the k-th one the "process" dies — that call and every later one raise `Killed` (a
BaseException, so no ``except Exception`` of the library runs) and nothing more reaches the
disk. Then the store is reopened from disk, as a new process would, and collection resumes.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np
import pytest
from synthetic_data import synthetic_episode
from zarr.storage import LocalStore

from kstar_rl.data import collection
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.data.zarr_storage import ZarrStorage

EPISODES = 2
FAILING_SEED = 1  # the expert "fails" on this seed: its record is a write too
MUTATIONS = ("_set", "set_sync", "delete", "delete_sync", "delete_dir", "clear")


class Killed(BaseException):
    """The simulated SIGKILL."""


def fake_record(config: CollectionConfig, seed: int):
    """A deterministic rollout per seed, without physics."""
    if seed == FAILING_SEED:
        return seed, None, "expert failed after 3 keyframes"
    return seed, synthetic_episode(np.random.default_rng(seed), 12 + seed), ""


@contextlib.contextmanager
def killed_at(write: int | None, monkeypatch):
    """Every store mutation from the ``write``-th on (0-based) raises `Killed`; ``None``
    counts them without killing. Yields the list of mutations seen."""
    seen: list[str] = []
    with monkeypatch.context() as patch:
        for name in MUTATIONS:
            original = getattr(LocalStore, name)

            def wrapped(self, *args, _original=original, _name=name, **kwargs):
                if write is not None and len(seen) >= write:
                    raise Killed(f"killed before mutation {len(seen)} ({_name} {args[:1]})")
                seen.append(f"{_name} {args[:1]}")
                return _original(self, *args, **kwargs)

            patch.setattr(LocalStore, name, wrapped)
        yield seen


def contents(path: str) -> tuple[list[int], dict[str, np.ndarray]]:
    storage = ZarrStorage(path)
    frames = storage.get(slice(0, len(storage)))
    keys = frames.keys(include_nested=True, leaves_only=True)
    return storage.episode_seeds.tolist(), {str(k): frames.get(k).numpy() for k in keys}


@pytest.fixture
def reference(tmp_path, monkeypatch):
    monkeypatch.setattr(collection, "_record", fake_record)
    path = str(tmp_path / "reference.zarr")
    with killed_at(None, monkeypatch) as seen:
        collect(path, CollectionConfig("lift_ball", EPISODES))
    return contents(path), len(seen)


@pytest.mark.parametrize("stride", [7, pytest.param(1, marks=pytest.mark.slow)])
def test_a_kill_at_every_write_boundary_leaves_a_store_that_resumes(
    tmp_path, monkeypatch, reference, stride
):
    """A kill at every ``stride``-th boundary and at the last: every boundary in
    ``make test-all``; by default one in seven (about 20 kills, spread over the collection's
    creation, appends and records)."""
    (seeds, frames), writes = reference
    assert seeds == [0, 2] and writes > 100  # creation, key registration, two appends, records
    for k in sorted({*range(0, writes, stride), writes - 1}):
        path = str(tmp_path / f"killed_{k}.zarr")
        with killed_at(k, monkeypatch), pytest.raises(Killed):
            collect(path, CollectionConfig("lift_ball", EPISODES))
        if Path(path, "zarr.json").exists():  # before the root's write there is no store
            kept_seeds, kept = contents(path)  # reopens read-only, whatever the moment
            assert kept_seeds == seeds[: len(kept_seeds)], k
            rows = len(next(iter(kept.values()))) if kept else 0
            for key, value in kept.items():
                np.testing.assert_array_equal(value, frames[key][:rows], err_msg=f"{k} {key}")
        report = collect(path, CollectionConfig("lift_ball", EPISODES))
        assert report.committed == EPISODES, k
        resumed_seeds, resumed = contents(path)
        assert resumed_seeds == seeds, k
        assert resumed.keys() == frames.keys(), k
        for key, value in resumed.items():
            np.testing.assert_array_equal(value, frames[key], err_msg=f"{k} {key}")
        failed = ZarrStorage(path).attributes["collection"]["failed_seeds"]
        assert failed == {str(FAILING_SEED): "expert failed after 3 keyframes"}, k
