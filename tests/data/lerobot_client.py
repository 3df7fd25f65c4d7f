"""LeRobot's side of tests/data/test_lerobot_package.py: run by the Python of LeRobot's own
environment (`lerobot_env.lerobot_python`), never imported by the suite.

    python lerobot_client.py read ROOT OUT.npz BACKEND   what LeRobotDataset reads from ROOT
    python lerobot_client.py write ROOT EPISODES.npz     a dataset written by LeRobot's writer
    python lerobot_client.py append ROOT EPISODES.npz    an episode appended by LeRobot's writer

EPISODES.npz holds ``features`` (LeRobot's feature dict, as JSON), ``fps``, ``task`` and, per
episode ``e`` and feature ``name``, the frames ``e/name``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

REPO_ID = "local/kstar_rl"


def read(root: str, out: str, backend: str) -> None:
    """Counts, frames of every camera, statistics and windows as LeRobot reads them."""
    dataset = LeRobotDataset(REPO_ID, root=root, video_backend=backend)
    meta = dataset.meta
    fps = meta.fps
    last = dataset.num_frames - 1
    picks = sorted({0, last, *(int(e["dataset_from_index"]) for e in meta.episodes)})
    arrays: dict[str, np.ndarray] = {"picks": np.array(picks)}
    for index in picks:
        item = dataset[index]
        for key, value in item.items():
            if isinstance(value, torch.Tensor):
                arrays[f"item/{index}/{key}"] = value.numpy()
    for key, statistics in meta.stats.items():
        for name, value in statistics.items():
            arrays[f"stats/{key}/{name}"] = np.asarray(value)
    window = {"action": [0.0, 1 / fps, 2 / fps], "observation.tcp_pose": [-1 / fps, 0.0]}
    windowed = LeRobotDataset(REPO_ID, root=root, delta_timestamps=window, video_backend=backend)
    for index in (0, last):
        item = windowed[index]
        for key in (
            "action",
            "observation.tcp_pose",
            "action_is_pad",
            "observation.tcp_pose_is_pad",
        ):
            arrays[f"window/{index}/{key}"] = item[key].numpy()
    arrays["summary"] = np.array(
        json.dumps(
            {
                "episodes": meta.total_episodes,
                "frames": dataset.num_frames,
                "fps": fps,
                "tasks": list(meta.tasks.index),
                "camera_keys": meta.camera_keys,
                "dtypes": {k: str(v.dtype) for k, v in dataset[0].items() if hasattr(v, "dtype")},
            }
        )
    )
    np.savez(out, **arrays)


def _episodes(path: str) -> tuple[dict, int, str, list[dict[str, np.ndarray]]]:
    data = np.load(path)
    features = json.loads(str(data["features"]))
    count = 1 + max(int(k.split("/")[0]) for k in data.files if k[0].isdigit())
    episodes = [
        {k.split("/", 1)[1]: data[k] for k in data.files if k.startswith(f"{e}/")}
        for e in range(count)
    ]
    return features, int(data["fps"]), str(data["task"]), episodes


def _add(dataset: LeRobotDataset, episode: dict[str, np.ndarray], task: str) -> None:
    length = len(next(iter(episode.values())))
    for t in range(length):
        dataset.add_frame({**{k: v[t] for k, v in episode.items()}, "task": task})
    dataset.save_episode()


def write(root: str, episodes_file: str) -> None:
    features, fps, task, episodes = _episodes(episodes_file)
    for feature in features.values():
        feature["shape"] = tuple(feature["shape"])
    dataset = LeRobotDataset.create(
        REPO_ID, fps=fps, features=features, root=root, robot_type="kstar_rl", use_videos=True
    )
    for episode in episodes:
        _add(dataset, episode, task)
    dataset.finalize()


def append(root: str, episodes_file: str) -> None:
    """Resume the dataset, encoding new video as its cameras are encoded (LeRobot's own
    `from_video_info`; its default AV1 encoder refuses frames as small as the tests')."""
    from lerobot.configs.video import RGBEncoderConfig

    _, _, task, episodes = _episodes(episodes_file)
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    camera = next(f for f in info["features"].values() if f["dtype"] == "video")
    encoder = RGBEncoderConfig.from_video_info(camera["info"])
    dataset = LeRobotDataset.resume(REPO_ID, root=root, rgb_encoder=encoder)
    for episode in episodes:
        _add(dataset, episode, task)
    dataset.finalize()
    reread = LeRobotDataset(REPO_ID, root=root)
    print(json.dumps({"episodes": reread.meta.total_episodes, "frames": reread.num_frames}))


if __name__ == "__main__":
    command, *arguments = sys.argv[1:]
    {"read": read, "write": write, "append": append}[command](*arguments)
