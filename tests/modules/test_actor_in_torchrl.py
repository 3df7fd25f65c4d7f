"""The actor inside TorchRL: an env rollout and a Collector, with the policy transforms."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import InitTracker
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.evaluation import policy_env
from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser
from kstar_rl.modules.example_batch import policy_batch


def make_policy_env():
    return policy_env("lift_ball", history=2, max_episode_steps=3)


def test_rollout_and_collector():
    torch.manual_seed(0)
    actor = KStarActor(KStarDiffuser(KStarConfig.cpu()).eval())
    env = make_policy_env()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(2, actor)
    assert rollout["action"].shape == (2, 16)
    # the env executes the chunk's first keyframe (the chunk's keyframes differ: this can fail)
    assert torch.equal(rollout["action"], rollout["action_chunk"][:, 0])
    assert not torch.allclose(rollout["action_chunk"][:, 0], rollout["action_chunk"][:, -1])
    assert rollout["predicted_joint_pos"].shape == (2, 2, 14)
    assert rollout["next", "observation", "joint_pos"].shape == (2, 3, 14)
    collector = Collector(
        make_policy_env,
        actor,
        frames_per_batch=2,
        total_frames=2,
        auto_register_policy_transforms=False,
    )
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch["action_chunk"].shape == (2, 2, 16)
    assert "success" in batch["next"].keys()


def test_executing_two_keyframes_of_a_chunk_samples_half_as_often():
    """``n_execute=2``: the second keyframe of each chunk is executed before sampling again,
    and an episode start (``is_init``) begins a new plan."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(chunk=3)).eval()
    actor = KStarActor(model, n_execute=2)
    calls = []
    original = model.sample
    model.sample = lambda observation, *a: (
        calls.append(len(observation)) or original(observation, *a)
    )
    env = policy_env("lift_ball", history=2, max_episode_steps=3)
    env.append_transform(InitTracker())
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(3, actor)  # 3 keyframes: plan, execute its 2nd, plan again
    assert calls == [1, 1]
    chunks = rollout["action_chunk"]
    assert torch.equal(chunks[0], chunks[1]) and not torch.equal(chunks[1], chunks[2])
    assert torch.equal(rollout["action"][0], chunks[0, 0])
    assert torch.equal(rollout["action"][1], chunks[0, 1])  # the plan's second keyframe
    assert torch.equal(rollout["action"][2], chunks[2, 0])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        env.rollout(1, actor, auto_reset=True)  # a reset: is_init starts a new plan
    assert calls == [1, 1, 1]
    with pytest.raises(KeyError, match="needs 'is_init'"):
        KStarActor(model, n_execute=2)(policy_env("lift_ball", history=2).reset(seed=0))
    with pytest.raises(ValueError, match=r"n_execute must be in 1\.\.3"):
        KStarActor(model, n_execute=4)


def test_temporal_ensembling_averages_every_plan_made_for_this_keyframe():
    """``ensemble=k``: a plan every keyframe; the executed keyframe is ACT's weighted mean of the
    predictions for it (weights exp(-k i), i = 0 the oldest), quaternions renormalised; an
    episode start forgets the older plans."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(chunk=3)).eval()
    k = 0.5
    actor = KStarActor(model, ensemble=k)
    env = policy_env("lift_ball", history=2, max_episode_steps=4)
    env.append_transform(InitTracker())
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(3, actor)
    chunks, actions = rollout["action_chunk"], rollout["action"]

    def act_mean(predictions):  # ACT's rule, oldest first; quaternions signed as the newest
        stacked = torch.stack(predictions).unflatten(-1, (2, 8)).clone()
        quaternions = stacked[..., 3:7]
        flip = (quaternions * quaternions[-1]).sum(-1, keepdim=True) < 0
        stacked[..., 3:7] = torch.where(flip, -quaternions, quaternions)
        weights = torch.exp(-k * torch.arange(len(predictions), dtype=torch.float32))
        return (stacked.flatten(-2) * (weights / weights.sum())[:, None]).sum(0)

    expected = [
        [chunks[0, 0]],
        [chunks[0, 1], chunks[1, 0]],
        [chunks[0, 2], chunks[1, 1], chunks[2, 0]],
    ]
    for t, predictions in enumerate(expected):
        mean = act_mean(predictions).unflatten(-1, (2, 8))
        got = actions[t].unflatten(-1, (2, 8))
        torch.testing.assert_close(got[:, :3], mean[:, :3])  # positions
        torch.testing.assert_close(got[:, 7], mean[:, 7])  # grippers
        torch.testing.assert_close(got[:, 3:7].norm(dim=-1), torch.ones(2))
        quaternion = torch.nn.functional.normalize(mean[:, 3:7], dim=-1)
        torch.testing.assert_close(got[:, 3:7], quaternion)
    assert not torch.allclose(actions[2], chunks[2, 0])  # the mean, not the newest plan
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        after = env.rollout(1, actor, auto_reset=True)  # a reset: only the new plan counts
    torch.testing.assert_close(after["action"][0], after["action_chunk"][0, 0])
    with pytest.raises(ValueError, match="n_execute must be 1"):
        KStarActor(model, n_execute=2, ensemble=0.01)
    with pytest.raises(ValueError, match="ensemble must be a finite weight"):
        KStarActor(model, ensemble=-1.0)
    with pytest.raises(KeyError, match="ensemble needs 'is_init'"):
        KStarActor(model, ensemble=0.01)(policy_env("lift_ball", history=2).reset(seed=0))


def test_small_cpu_batches_sample_on_one_thread_and_the_setting_is_restored():
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    seen = []
    model.denoiser.out.register_forward_hook(lambda *_: seen.append(torch.get_num_threads()))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        KStarActor(model, steps=2)(policy_batch(batch=1).select("observation"))
        KStarActor(model, steps=2)(policy_batch(batch=8).select("observation"))
        KStarActor(model, steps=2)(policy_batch(batch=9).select("observation"))
        KStarActor(model, steps=2, threads=2)(policy_batch(batch=1).select("observation"))
        assert seen == [1, 1, 1, 1, 2, 2, 2, 2]  # 1 and 8 rows, 9 rows (torch's 2), forced 2
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(ValueError, match="threads must be a positive integer or None, got 0"):
        KStarActor(model, threads=0)


def test_rows_sample_alone_what_they_sample_together_and_plans_restart_per_row():
    """Deterministic sampling gives each row what it gets alone (ParallelEnv workers sample
    what one env would), RANDOM sampling is fresh, any batch shape maps to actions of that
    shape, and with ``n_execute=2`` only the rows that start an episode or finished their plan
    sample again."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(chunk=3)).eval()
    batch = policy_batch(batch=3, chunk=3).select("observation")
    actor = KStarActor(model, steps=2, seed=7)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        together = actor(batch.clone())
        alone = [actor(batch[i : i + 1].clone()) for i in range(3)]
        unbatched = actor(batch[1].clone())  # batch [] -> an action of the env's shape
        grid = actor(torch.stack([batch[:2], batch[1:]]).clone())  # batch [2, 2]
        other_seed = KStarActor(model, steps=2, seed=8)(batch.clone())
    for i in range(3):
        torch.testing.assert_close(together["action"][i], alone[i]["action"][0])
        torch.testing.assert_close(together["action_chunk"][i], alone[i]["action_chunk"][0])
    assert unbatched["action"].shape == (16,) and unbatched["action_chunk"].shape == (3, 16)
    torch.testing.assert_close(unbatched["action"], together["action"][1])
    assert grid["action"].shape == (2, 2, 16) and grid["predicted_joint_pos"].shape == (2, 2, 3, 14)
    torch.testing.assert_close(grid["action"][1, 0], together["action"][1])
    assert not torch.allclose(other_seed["action"], together["action"])  # the seed is used
    with set_exploration_type(ExplorationType.RANDOM):
        first, second = actor(batch.clone())["action"], actor(batch.clone())["action"]
    assert not torch.allclose(first, second)  # fresh noise at every call

    planner = KStarActor(model, steps=2, n_execute=2)
    rows = batch.clone()
    rows.set("is_init", torch.tensor([[True], [True], [True]]))
    calls = []
    original = model.sample
    model.sample = lambda observation, *a, **k: (
        calls.append(len(observation)) or original(observation, *a, **k)
    )
    later = policy_batch(batch=3, chunk=3, seed=9).select("observation")  # a new view
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        first = planner(rows.clone())
        planned, planned_joints = first["action_chunk"], first["predicted_joint_pos"]
        later.set("is_init", torch.tensor([[False], [True], [False]]))
        second = planner(later.clone())  # row 1 restarts; rows 0 and 2 execute keyframe 2
        third = planner(later.set("is_init", torch.zeros(3, 1, dtype=torch.bool)).clone())
        fresh = KStarActor(model, steps=2)(later[1:2].clone())  # row 1's new plan alone
    assert calls == [3, 1, 2, 1]  # all, the restarted row, the two run out, row 1 alone
    torch.testing.assert_close(second["action"][0], planned[0, 1])
    torch.testing.assert_close(second["action"][2], planned[2, 1])
    torch.testing.assert_close(second["action"][1], fresh["action"][0])
    torch.testing.assert_close(second["predicted_joint_pos"][1], fresh["predicted_joint_pos"][0])
    torch.testing.assert_close(second["predicted_joint_pos"][0], planned_joints[0])
    torch.testing.assert_close(third["action"][1], fresh["action_chunk"][0, 1])  # its 2nd


def test_posture_in_action_appends_the_joint_heads_angles_or_nan_without_it():
    batch = policy_batch(batch=2).select("observation")
    with_head = KStarActor(KStarDiffuser(KStarConfig.cpu()).eval(), steps=2, posture_in_action=True)
    assert with_head.action_dim == 16 + 14
    assert with_head.out_keys == ["action", "action_chunk", "predicted_joint_pos"]
    out = with_head(batch.clone())
    torch.testing.assert_close(out["action"][:, 16:], out["predicted_joint_pos"][:, 0])
    torch.testing.assert_close(out["action"][:, :16], out["action_chunk"][:, 0])
    grid = with_head(torch.stack([batch, batch]).clone())  # batch [2, 2]: the last axis grows
    assert grid["action"].shape == (2, 2, 30)
    torch.testing.assert_close(grid["action"][..., 16:], grid["predicted_joint_pos"][..., 0, :])
    without = KStarActor(
        KStarDiffuser(KStarConfig.cpu().dp_ee()).eval(), steps=2, posture_in_action=True
    )
    assert without.out_keys == ["action", "action_chunk"] and without.action_dim == 30
    action = without(policy_batch(batch=2).select("observation"))["action"]
    assert (
        action.shape == (2, 30) and action[:, 16:].isnan().all() and action[:, :16].isfinite().all()
    )
    assert KStarActor(KStarDiffuser(KStarConfig.cpu()).eval()).action_dim == 16


def test_ensembling_rows_together_is_ensembling_each_alone():
    """Temporal ensembling is per row: a batch of two envs executes what each would alone,
    also when one row starts a new episode in the middle."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu(chunk=3)).eval()
    together = KStarActor(model, steps=2, ensemble=0.3)
    alone = [KStarActor(model, steps=2, ensemble=0.3) for _ in range(2)]
    starts = ([True, True], [False, False], [False, True], [False, False])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for call, started in enumerate(starts):
            rows = policy_batch(batch=2, chunk=3, seed=call).select("observation")
            rows.set("is_init", torch.tensor(started).reshape(2, 1))
            both = together(rows.clone())
            assert both["action"].shape == (2, 16)
            for i in range(2):
                one = alone[i](rows[i : i + 1].clone())
                torch.testing.assert_close(both["action"][i], one["action"][0])
                torch.testing.assert_close(
                    both["predicted_joint_pos"][i], one["predicted_joint_pos"][0]
                )


def test_the_actors_settings_reach_the_sampler_and_bad_ones_are_refused():
    model = KStarDiffuser(KStarConfig.cpu(chunk=3)).eval()
    calls = []
    model.sample = lambda observation, steps, sampler, generators, **extra: (
        calls.append((len(observation), steps, sampler, extra))
        or (torch.zeros(len(observation), 3, 16), None)
    )
    KStarActor(model, steps=3, sampler="ddpm", compile=True)(
        policy_batch(batch=2).select("observation")
    )
    KStarActor(model)(policy_batch(batch=1).select("observation"))
    assert calls == [(2, 3, "ddpm", {"compiled": True}), (1, None, None, {})]
    assert KStarActor(model, compile=True).compile is True and KStarActor(model).compile is False
    assert KStarActor(model).seed == 0
    assert "is_init" not in KStarActor(model).in_keys
    assert "is_init" in KStarActor(model, n_execute=2).in_keys
    assert "is_init" in KStarActor(model, ensemble=0.0).in_keys  # k = 0: a plain mean
    assert KStarActor(model, n_execute=3).n_execute == 3  # the whole chunk
    assert KStarActor(model, threads=1).threads == 1
    refused = {
        "threads must be a positive integer or None, got True": dict(threads=True),
        "threads must be a positive integer or None, got 1.0": dict(threads=1.0),
        "n_execute must be an integer, got True": dict(n_execute=True),
        "n_execute must be an integer, got 1.5": dict(n_execute=1.5),
        r"n_execute must be in 1\.\.3 \(the chunk\), got 0": dict(n_execute=0),
        "ensemble must be a finite weight k >= 0, got inf": dict(ensemble=float("inf")),
        "ensemble must be a finite weight k >= 0, got True": dict(ensemble=True),
        "ensemble must be a finite weight k >= 0, got 'x'": dict(ensemble="x"),
        "ensemble replans at every keyframe: n_execute must be 1, got 2": dict(
            ensemble=0.1, n_execute=2
        ),
    }
    for message, settings in refused.items():
        with pytest.raises(ValueError, match=f"^{message}$"):
            KStarActor(model, **settings)
    with pytest.raises(
        KeyError,
        match=r"n_execute=2 needs 'is_init' .*\(append torchrl's InitTracker\(\) to the env\)",
    ):
        KStarActor(model, n_execute=2)(policy_batch(batch=1).select("observation"))
