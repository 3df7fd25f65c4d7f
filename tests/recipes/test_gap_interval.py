"""`mean_gap_interval`: the bootstrap interval of one policy's mean success over another's."""

from __future__ import annotations

import numpy as np
import pytest

from kstar_rl.evaluation import mean_gap_interval


def runs(*rates: float, episodes: int = 100) -> list[list[bool]]:
    """One training seed per rate, each with exactly that fraction of successes."""
    return [[i < round(r * episodes) for i in range(episodes)] for r in rates]


def test_equal_policies_have_no_gap():
    gap, low, high = mean_gap_interval([runs(0.6, 0.5, 0.7)], [runs(0.6, 0.5, 0.7)])
    assert gap == 0.0 and low < 0 < high


def test_certain_outcomes_have_a_point_interval():
    assert mean_gap_interval([runs(1.0, 1.0)], [runs(0.0, 0.0)]) == (1.0, 1.0, 1.0)


def test_episode_noise_alone_matches_the_binomial_spread():
    gap, low, high = mean_gap_interval([runs(0.7, 0.7, 0.7)], [runs(0.5, 0.5, 0.5)], seed=1)
    # 300 episodes each: the difference's standard error is sqrt(.21/300 + .25/300) = 0.039
    assert gap == pytest.approx(0.2)
    assert low == pytest.approx(0.2 - 1.96 * 0.039, abs=0.01)
    assert high == pytest.approx(0.2 + 1.96 * 0.039, abs=0.01)


def test_spread_between_training_seeds_widens_the_interval():
    steady = mean_gap_interval([runs(0.5, 0.5, 0.5)], [runs(0.3, 0.3, 0.3)])
    spread = mean_gap_interval([runs(0.2, 0.5, 0.8)], [runs(0.3, 0.3, 0.3)])
    assert steady[0] == pytest.approx(spread[0])
    assert spread[2] - spread[1] > 2 * (steady[2] - steady[1])


def test_the_gap_is_the_mean_over_tasks():
    first = [runs(0.9, 0.8), runs(0.4, 0.6)]
    second = [runs(0.7, 0.7), runs(0.5, 0.5)]
    gap, low, high = mean_gap_interval(first, second)
    assert gap == pytest.approx(np.mean([0.85 - 0.7, 0.5 - 0.5]))
    assert low < gap < high


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="same tasks"):
        mean_gap_interval([runs(0.5)], [runs(0.5), runs(0.5)])
    with pytest.raises(ValueError, match="at least one episode"):
        mean_gap_interval([[[]]], [runs(0.5)])
