"""Each experiment tracker receives the scalars and an evaluation video through TorchRL's
logger (W&B offline, MLflow on a local file store): what each writes is read back."""

from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest

from kstar_rl.training.trackers import log_video_file, make_logger, read_video

FRAMES = (np.arange(12)[:, None, None, None] * 20 + np.zeros((12, 32, 32, 3))).astype(np.uint8)


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "lift_ball_seed100000.mp4"
    iio.imwrite(path, FRAMES, fps=10, codec="libx264")
    return path


def log_both(kind, tmp_path, video):
    logger = make_logger(kind, tmp_path / "logs", "train")
    for step in (1, 2):
        logger.log_scalar("loss_diffusion", 1.0 / step, step=step)
    log_video_file(logger, "eval/lift_ball", video, step=2)
    return logger


def test_a_video_file_reads_back_with_its_frames_and_rate(video):
    frames, fps = read_video(video)
    assert frames.shape == (12, 32, 32, 3) and fps == pytest.approx(10)
    assert np.abs(frames.astype(int) - FRAMES).mean() < 3


def test_csv(tmp_path, video):
    log_both("csv", tmp_path, video)
    rows = (tmp_path / "logs" / "train" / "scalars" / "loss_diffusion.csv").read_text()
    assert rows.splitlines() == ["1,1.0", "2,0.5"]
    assert (tmp_path / "logs" / "train" / "videos" / "eval_lift_ball_2.mp4").is_file()


def test_tensorboard(tmp_path, video):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logger = log_both("tensorboard", tmp_path, video)
    logger.experiment.flush()
    events = EventAccumulator(str(logger.log_dir), size_guidance={"images": 0}).Reload()
    assert [e.value for e in events.Scalars("loss_diffusion")] == [1.0, 0.5]
    (clip,) = events.Images("eval/lift_ball")  # TensorBoard keeps a video as an animated GIF
    assert clip.step == 2 and (clip.width, clip.height) == (32, 32)


def test_wandb_offline(tmp_path, video, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    logger = log_both("wandb", tmp_path, video)
    logger.experiment.finish()
    (run,) = (tmp_path / "logs" / "wandb").glob("offline-run-*")
    assert list(run.rglob("*.wandb"))  # the run's record, synced later with `wandb sync`
    media = list((run / "files" / "media" / "videos").rglob("*.mp4"))
    assert media and read_video(media[0])[0].shape[1:] == (32, 32, 3)


def test_mlflow(tmp_path, video):
    pytest.importorskip("mlflow")
    import mlflow

    logger = log_both("mlflow", tmp_path, video)
    run = mlflow.active_run().info
    mlflow.end_run()
    client = mlflow.MlflowClient(tracking_uri=(tmp_path / "logs").as_uri())
    history = client.get_metric_history(run.run_id, "loss_diffusion")
    assert [(m.step, m.value) for m in history] == [(1, 1.0), (2, 0.5)]
    artifacts = [a.path for a in client.list_artifacts(run.run_id, "videos/eval/lift_ball/step2")]
    assert artifacts == ["videos/eval/lift_ball/step2/lift_ball_seed100000.mp4"]
    assert logger.id == run.experiment_id
    json.dumps(artifacts)
