"""Evaluation's tally: an errored episode is a failure and an error, whatever its flags say;
and the split of seeds over workers."""

from __future__ import annotations

from types import SimpleNamespace

import torch
from tensordict import TensorDict

from kstar_rl.evaluation.local import _EpisodeLedger, _worker_env_fns
from kstar_rl.modules import KStarConfig


def steps(seeds, done, success, error, traj=None, ik=None, collision=None, stage=None):
    """One collector batch of finished-or-not env steps (trajectory ids 0, 1, ... unless
    given; no IK failure, self-collision or stage unless given)."""
    n = len(seeds)
    column = lambda values: torch.tensor(values).reshape(n, 1)  # noqa: E731
    nxt = {
        "episode_seed": torch.tensor(seeds),
        "done": column(done),
        "success": column(success),
        "episode_error": column(error),
        "ik_failure": torch.tensor(ik) if ik is not None else torch.zeros(n, 2, dtype=torch.bool),
        "self_collision": column(collision if collision is not None else [False] * n),
    }
    if stage is not None:
        nxt["task_stage"] = column(stage)
    traj_ids = torch.tensor(traj) if traj is not None else torch.arange(n)
    return TensorDict({("collector", "traj_ids"): traj_ids, "next": nxt}, batch_size=[n])


def test_an_errored_episode_counts_as_an_error_and_a_failure():
    ledger = _EpisodeLedger({1, 2, 3})
    # seed 1 succeeds; seed 2 raised in a step that also reported success; seed 3 failed
    ledger.add(steps([1, 2, 3], [True, True, True], [True, True, False], [False, True, False]))
    assert ledger.finished
    results = {seed: ledger.done[seed] for seed in (1, 2, 3)}
    assert results[1].success and not results[1].error
    assert results[1].stage == -1 and results[1].keyframe_steps == 1  # an env without stages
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


def test_an_episodes_steps_flags_and_stage_accumulate_over_batches_per_trajectory():
    """Each trajectory counts its keyframe steps and ORs its IK failures (either arm) and
    self-collisions over every batch until it is done; the stage is the last step's; a seed
    not wanted, or one already finished, is not recorded."""

    def batch(traj, seeds, done, ik, collision, stage):
        n = len(traj)
        return steps(seeds, done, [True] * n, [False] * n, traj, ik, collision, stage)

    ledger = _EpisodeLedger({5, 6})
    ledger.add(
        batch(
            [0, 1], [5, 6], [False, False], [[False, True], [False, False]], [False, False], [1, 1]
        )
    )
    ledger.add(
        batch(
            [0, 1], [5, 6], [False, True], [[False, False], [False, False]], [False, True], [2, 3]
        )
    )
    assert set(ledger.done) == {6} and not ledger.finished
    assert ledger.done[6].keyframe_steps == 2 and ledger.done[6].self_collision
    assert not ledger.done[6].ik_failure and ledger.done[6].stage == 3
    # trajectory 2 reruns seed 6 (a worker's next episode with a seed already done), 3 is unwanted
    ledger.add(
        batch([0, 2, 3], [5, 6, 9], [True, True, True], [[False] * 2] * 3, [False] * 3, [4, 0, 0])
    )
    assert ledger.finished and set(ledger.done) == {5, 6}
    five = ledger.done[5]
    assert five.keyframe_steps == 3 and five.ik_failure and not five.self_collision
    assert five.stage == 4 and five.success and five.seed == 5
    assert ledger.done[6].keyframe_steps == 2 and ledger.open == {}
