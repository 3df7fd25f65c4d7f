"""Training-time evaluation (and with it best.pt) reads the EMA weights, not the raw ones."""

import pytest

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.training import TrainSettings
from kstar_rl.training import loop as training_loop


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("ema-demos") / "lift_ball.zarr")
    collect(path, CollectionConfig("lift_ball", 1))
    return path


def test_training_time_evaluation_reads_the_ema_policy(store, tmp_path, monkeypatch):
    settings = TrainSettings(
        store=store, out_dir=str(tmp_path), steps=2, batch_size=4, progress=False, logger=""
    )
    run = training_loop.build_run(settings)
    training_loop.train_step(run, [run.buffer.sample()])
    evaluated = []

    class Report:
        success_rate, video = 0.5, None

    def fake_evaluate(model, task, episodes, **kwargs):
        evaluated.append(model)
        return Report()

    monkeypatch.setattr(training_loop, "evaluate", fake_evaluate)
    mean, rates = training_loop.evaluate_run(run)
    assert mean == 0.5 and rates == {"lift_ball": 0.5}
    assert evaluated and all(m is run.ema.module for m in evaluated)
    assert evaluated[0] is not run.model
