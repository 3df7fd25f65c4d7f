"""The evaluation report: every field of the summary, its table, the Wilson interval against
known values, and a report read back equal to the one written."""

from __future__ import annotations

import pytest

from kstar_rl.evaluation.report import (
    EVAL_SEED_OFFSET,
    EpisodeResult,
    EvaluationReport,
    mean_gap_interval,
    wilson_interval,
)


def episodes() -> list[EpisodeResult]:
    return [
        EpisodeResult(100000, True, 10, False, False, stage=4),
        EpisodeResult(100001, False, 20, True, False, error="IK diverged", stage=2),
        EpisodeResult(100002, True, 30, False, True, stage=4),
        EpisodeResult(100003, False, 40, False, False),  # an env that reports no stages
        EpisodeResult(100004, False, 50, False, False, stage=0),  # stopped before stage 1
    ]


def test_wilson_interval_against_known_values():
    # the 95% Wilson score intervals of 8/10, 0/10, 10/10 and 1/2 (z = 1.96)
    assert wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(1, 2) == pytest.approx((0.0945, 0.9055), abs=1e-4)
    low, high = wilson_interval(3, 10)
    assert (low, high) == pytest.approx(
        (1 - wilson_interval(7, 10)[1], 1 - wilson_interval(7, 10)[0])
    )
    wide = wilson_interval(8, 10, z=2.576)  # 99%
    assert wide == pytest.approx((0.4008, 0.9599), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_reports_every_rate_and_where_episodes_stopped():
    report = EvaluationReport("aloha_insertion", episodes(), seconds=12.5, video="v.mp4")
    assert report.success_rate == 0.4
    summary = report.summary()
    low, high = wilson_interval(2, 5)
    assert summary == {
        "task": "aloha_insertion",
        "episodes": 5,
        "success_rate": 0.4,
        "success_ci95": [low, high],
        "ik_failure_rate": 0.2,
        "self_collision_rate": 0.2,
        "mean_keyframe_steps": 30.0,
        "errors": 1,
        "stages": {0: 1, 2: 1, 4: 2},
        "seconds": 12.5,
        "video": "v.mp4",
    }
    assert list(summary["stages"]) == [0, 2, 4]  # in stage order
    assert report.table() == (
        "| task | episodes | success | 95% CI | IK failure | self-collision | keyframes "
        "| errors |\n|---|---|---|---|---|---|---|---|\n"
        f"| aloha_insertion | 5 | 40% | {low:.0%}–{high:.0%} | 20% | 20% | 30.0 | 1 |"
    )
    one = EvaluationReport("lift_ball", episodes()[:1]).summary()
    assert one["success_rate"] == 1.0 and one["episodes"] == 1


def test_an_empty_report_has_zero_rates_and_the_whole_interval():
    report = EvaluationReport("lift_ball")
    assert report.success_rate == 0.0
    summary = report.summary()
    assert summary["episodes"] == 0 and summary["success_ci95"] == [0.0, 1.0]
    assert summary["success_rate"] == summary["ik_failure_rate"] == 0.0
    assert summary["self_collision_rate"] == summary["mean_keyframe_steps"] == 0.0
    assert summary["errors"] == 0 and summary["stages"] == {} and summary["video"] is None


def test_a_report_read_back_equals_the_one_written(tmp_path):
    report = EvaluationReport("aloha_insertion", episodes(), seconds=3.25, video="a.mp4, b.mp4")
    path = tmp_path / "aloha_insertion_evaluation.json"
    report.write_json(path)
    again = EvaluationReport.read_json(str(path))
    assert again == report
    assert again.episodes[1].error == "IK diverged" and again.episodes[3].stage == -1
    assert again.video == "a.mp4, b.mp4"


def test_evaluation_seeds_start_far_from_the_demonstrations():
    assert EVAL_SEED_OFFSET == 100_000


def test_the_gap_interval_is_reproducible_with_its_default_seed():
    """The published intervals come from the default seed and draw count: the same call gives
    the same numbers (pinned here), and another seed other ones."""
    first = [[[i < 60 for i in range(100)], [i < 70 for i in range(100)]]]
    second = [[[i < 50 for i in range(100)], [i < 45 for i in range(100)]]]
    gap, low, high = mean_gap_interval(first, second)
    assert (gap, low, high) == mean_gap_interval(first, second)
    assert gap == pytest.approx(0.175)
    assert (round(low, 4), round(high, 4)) == PINNED_GAP_INTERVAL
    assert mean_gap_interval(first, second, seed=1)[1:] != (low, high)


PINNED_GAP_INTERVAL = (0.055, 0.295)  # from 10,000 draws at seed 0
