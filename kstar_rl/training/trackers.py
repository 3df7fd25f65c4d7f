"""Experiment trackers: TorchRL's loggers, and evaluation videos sent to each in its own form.

``logger=csv|tensorboard|wandb|mlflow`` builds TorchRL's logger (`get_logger`; the extras
``tensorboard``, ``wandb`` and ``mlflow`` install each; W&B honours ``WANDB_MODE=offline``).
Videos: TensorBoard and W&B take the frames through TorchRL's ``log_video`` (moviepy encodes
them); TorchRL's CSV and MLflow video paths encode with torchcodec, which needs a system
FFmpeg, so there the filmed mp4 (imageio-ffmpeg's own FFmpeg) is copied into the CSV log's
``videos/`` folder or logged as an MLflow artifact under ``videos/``. TensorBoard's video
summary (torch's) needs moviepy 1.x, hence the extra's pin.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import torch
from torchrl.record.loggers import Logger, get_logger

TRACKERS = ("csv", "tensorboard", "wandb", "mlflow")
EXTRAS = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}


def make_logger(kind: str | None, log_dir: str | Path, experiment: str) -> Logger | None:
    """TorchRL's logger of ``kind`` writing under ``log_dir`` (None or "": no logger)."""
    if not kind:
        return None
    if kind not in TRACKERS:
        raise ValueError(f"logger must be one of {TRACKERS} or empty, got {kind!r}")
    try:
        if kind == "mlflow":
            return _mlflow_logger(Path(log_dir), experiment)
        return get_logger(kind, logger_name=str(log_dir), experiment_name=experiment)
    except ImportError as error:
        raise ImportError(
            f"logger={kind!r} needs its package: pip install 'kstar-rl[{EXTRAS[kind]}]'"
        ) from error


def _mlflow_logger(log_dir: Path, experiment: str) -> Logger:
    """MLflow at ``MLFLOW_TRACKING_URI`` when set (a server, a database), else a file store in
    ``log_dir`` as TorchRL's ``get_logger`` makes it; MLflow 3 refuses new file stores unless
    ``MLFLOW_ALLOW_FILE_STORE`` says otherwise, which this local default sets."""
    from torchrl.record.loggers.mlflow import MLFlowLogger

    uri = os.environ.get("MLFLOW_TRACKING_URI")
    if not uri:
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
        uri = log_dir.absolute().as_uri()
    return MLFlowLogger(exp_name=experiment, tracking_uri=uri)


def read_video(path: str | Path) -> tuple[np.ndarray, float]:
    """``[T, H, W, 3]`` uint8 frames and the fps of an mp4 or GIF file."""
    import imageio.v3 as iio

    frames = np.asarray(iio.imread(path, index=None))[..., :3]
    meta = iio.immeta(path)
    fps = float(meta.get("fps") or 1000.0 / float(meta.get("duration") or 100))
    return frames, fps


def log_video_file(logger: Logger, name: str, path: str | Path, step: int) -> None:
    """Send the video at ``path`` to ``logger`` under ``name`` at ``step`` (module docstring)."""
    path = Path(path)
    kind = type(logger).__name__
    if kind == "CSVLogger":
        folder = Path(logger.experiment.log_dir) / "videos"
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, folder / f"{name.replace('/', '_')}_{step}{path.suffix}")
    elif kind == "MLFlowLogger":
        import mlflow

        mlflow.set_experiment(experiment_id=logger.id)
        mlflow.log_artifact(str(path), artifact_path=f"videos/{name}/step{step}")
    else:
        frames, fps = read_video(path)
        video = torch.from_numpy(frames).permute(0, 3, 1, 2).unsqueeze(0)  # [1, T, 3, H, W]
        logger.log_video(name, video, step=step, fps=round(fps))
