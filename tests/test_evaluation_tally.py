"""Evaluation's tally: an errored episode is a failure and an error, whatever its flags say;
and the split of seeds over workers."""

from __future__ import annotations

from types import SimpleNamespace

import torch
from tensordict import TensorDict

from kstar_rl.evaluation.local import _EpisodeLedger, _worker_env_fns
from kstar_rl.modules import KStarConfig


def steps(seeds, done, success, error) -> TensorDict:
    n = len(seeds)
    column = lambda values: torch.tensor(values).reshape(n, 1)  # noqa: E731
    return TensorDict(
        {
            ("collector", "traj_ids"): torch.arange(n),
            "next": {
                "episode_seed": torch.tensor(seeds),
                "done": column(done),
                "success": column(success),
                "episode_error": column(error),
                "ik_failure": torch.zeros(n, 2, dtype=torch.bool),
                "self_collision": column([False] * n),
            },
        },
        batch_size=[n],
    )


def test_an_errored_episode_counts_as_an_error_and_a_failure():
    ledger = _EpisodeLedger({1, 2, 3})
    # seed 1 succeeds; seed 2 raised in a step that also reported success; seed 3 failed
    ledger.add(steps([1, 2, 3], [True, True, True], [True, True, False], [False, True, False]))
    assert ledger.finished
    results = {seed: ledger.done[seed] for seed in (1, 2, 3)}
    assert results[1].success and not results[1].error
    assert not results[2].success and results[2].error
    assert not results[3].success and not results[3].error


def test_workers_split_the_seeds_each_rolled_out_once_and_filmed_where_it_runs(tmp_path):
    """Worker w takes every workers-th seed from the w-th: together all seeds, none twice."""
    model = SimpleNamespace(config=KStarConfig.cpu())
    wanted, filmed = list(range(100, 107)), [100, 101]
    fns = _worker_env_fns(
        model, "lift_ball", wanted, filmed, 3, tmp_path, tmp_path / "log", {}, False
    )
    seeds = [fn.args[2] for fn in fns]
    assert seeds == [[100, 103, 106], [101, 104], [102, 105]]
    assert [fn.args[3] for fn in fns] == [[100], [101], []]
