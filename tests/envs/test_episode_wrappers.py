"""The evaluation wrappers: scheduled seeds, exceptions as recorded failures, filmed episodes,
and their info entries through `make_torchrl_env`."""

import json

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from kstar_rl.envs import BimanualEnv, make_torchrl_env
from kstar_rl.envs.episode_wrappers import EpisodeErrors, FilmEpisodes, SeedSchedule


@pytest.fixture(scope="module")
def base():
    env = BimanualEnv("lift_ball", render_mode="rgb_array")
    yield env
    env.close()


def test_seed_schedule_gives_each_reset_its_seed(base):
    expected = [base.reset(seed=s)[0]["object_state"].copy() for s in (7, 3)]
    env = SeedSchedule(base, [7, 3])
    for seed, state in zip((7, 3), expected, strict=True):
        obs, info = env.reset()
        assert info["episode_seed"] == seed
        np.testing.assert_array_equal(obs["object_state"], state)
    obs, info = env.reset()  # the schedule is spent: an extra, unseeded episode
    assert info["episode_seed"] == -1


def test_an_exception_in_step_ends_the_episode_and_is_logged(base, tmp_path):
    log = tmp_path / "errors.jsonl"
    env = EpisodeErrors(SeedSchedule(base, [11]), log)
    obs, info = env.reset()
    assert not info["episode_error"]
    bad = np.full(16, np.nan, dtype=np.float32)  # BimanualEnv refuses non-finite actions
    obs2, reward, terminated, truncated, info = env.step(bad)
    assert terminated and not truncated and reward == 0.0
    assert info["episode_error"] and not info["success"]
    np.testing.assert_array_equal(obs2["joint_pos"], obs["joint_pos"])
    record = json.loads(log.read_text())
    assert (
        record["seed"] == 11 and "finite" in record["error"] and "Traceback" in record["traceback"]
    )


def test_only_the_wanted_seeds_are_filmed(base, tmp_path):
    env = FilmEpisodes(SeedSchedule(base, [5, 6]), [6], tmp_path, "lift_ball")
    steps = []
    base.add_control_step_hook(lambda: steps.append(1))
    for _ in range(2):
        steps.clear()
        obs, _ = env.reset()
        hold = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]])
        env.step(hold)
        env.env.env._steps = env.env.env.max_episode_steps - 1  # the next step truncates
        *_, truncated, _ = env.step(hold)
        assert truncated
    assert [p.name for p in tmp_path.iterdir()] == ["lift_ball_seed6.mp4"]
    # the motion between keyframes: a frame every 5 control steps (10 per simulated second),
    # the reset's, and the end of each keyframe not already on one
    frames = imageio.mimread(tmp_path / "lift_ball_seed6.mp4")
    assert len(steps) >= 5 and env.fps == 10.0
    assert 1 + len(steps) // 5 <= len(frames) <= 1 + len(steps) // 5 + 2
    assert frames[0].shape == env.render().shape


def test_a_filming_interval_below_one_is_refused(base, tmp_path):
    with pytest.raises(ValueError, match="every must be an integer >= 1, got 0"):
        FilmEpisodes(base, [0], tmp_path, "lift_ball", every=0)


def test_make_env_reads_the_wrappers_info_entries(tmp_path):
    env = make_torchrl_env(
        "lift_ball",
        wrappers=[lambda e: SeedSchedule(e, [42]), lambda e: EpisodeErrors(e, tmp_path / "l")],
    )
    td = env.reset()
    assert td["episode_seed"].item() == 42 and td["episode_seed"].dtype == torch.int64
    assert td["episode_error"].dtype == torch.bool
    td = env.rollout(1, auto_reset=False, tensordict=td)
    assert td["next", "episode_seed"].tolist() == [42]
    env.close()
