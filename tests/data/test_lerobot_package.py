"""LeRobot's own code as the judge of our LeRobot support (slow: .ci/run runs it after
`make test`). LeRobot 0.6.1 runs in its own Python 3.12 environment (`lerobot_env`); its side
of each check is tests/data/lerobot_client.py.

- an export opens in `LeRobotDataset` with both video backends: counts, every camera's frames,
  statistics and ``delta_timestamps`` windows agree with the store;
- a dataset written by LeRobot's writer imports here through a YAML mapping: FK poses within
  1 mm of the recorded ones, keyframes as the store's rule finds them;
- LeRobot's writer appends an episode to an export; the result loads in LeRobot and imports
  back here, the recorded episodes exact and the appended one with its keyframes.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot_env import lerobot_python

from kstar_rl.data import ZarrStorage, layout
from kstar_rl.data.keyframes import KeyframeRule, discover_keyframes
from kstar_rl.data.lerobot import LeRobotFolder, LeRobotMapping, export_lerobot, import_lerobot
from kstar_rl.keys import GRIPPER, GRIPPER_COMMAND, JOINT_COMMAND, JOINT_POS, JOINT_VEL, TCP_POSE

pytestmark = pytest.mark.slow
CLIENT = Path(__file__).with_name("lerobot_client.py")
PIXEL_ERROR = 12 / 255  # mean absolute error of a decoded frame, in LeRobot's [0, 1] units


@pytest.fixture(scope="module")
def lerobot() -> Path:
    return lerobot_python()


def run_client(python: Path, *arguments) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(Path(arguments[1]).parent)}
    result = subprocess.run(
        [str(python), str(CLIENT), *map(str, arguments)], capture_output=True, text=True, env=env
    )
    noise = ("Svt[", "Map:", "[mp4 @", "[libsvtav1 @")
    errors = "\n".join(x for x in result.stderr.splitlines() if not x.startswith(noise))
    assert result.returncode == 0, errors[-4000:]
    return result.stdout


def store_frames(storage: ZarrStorage) -> dict[str, np.ndarray]:
    frames = storage.get(torch.arange(len(storage)))
    return {layout.key_to_path(k): frames.get(k).numpy() for k in storage.keys}


@pytest.fixture(scope="module")
def exported(image_lift_ball_store, tmp_path_factory) -> Path:
    return export_lerobot(image_lift_ball_store, tmp_path_factory.mktemp("lerobot") / "export")


@pytest.mark.parametrize("backend", ["pyav", "torchcodec"])
def test_lerobot_reads_an_export_as_the_store_holds_it(
    lerobot, exported, image_lift_ball_store, tmp_path, backend
):
    out = tmp_path / "read.npz"
    run_client(lerobot, "read", exported, out, backend)
    read = np.load(out)
    summary = json.loads(str(read["summary"]))
    storage = ZarrStorage(image_lift_ball_store)
    store = store_frames(storage)
    folder = LeRobotFolder(exported)
    assert summary["episodes"] == storage.n_episodes and summary["frames"] == len(storage)
    assert summary["fps"] == 50 and summary["tasks"] == ["Lift the ball."]
    assert sorted(summary["camera_keys"]) == [
        "observation.images.front",
        "observation.images.overhead",
    ]
    assert summary["dtypes"]["observation.tcp_pose"] == "torch.float32"
    print(summary["dtypes"])
    names = folder.own["names"]
    for index in read["picks"]:
        for path, name in names.items():
            got = read[f"item/{index}/{name}"]
            want = store[path][index]
            if path.startswith("rgb/"):  # LeRobot: [3, H, W] float in [0, 1]
                assert got.shape == (3, *want.shape[:2]), name
                error = np.abs(got.transpose(1, 2, 0) - want / 255.0).mean()
                print(f"{backend} {name} frame {index}: {255 * error:.1f} grey levels")
                assert error < PIXEL_ERROR, (name, index, error)
            else:
                np.testing.assert_allclose(
                    got.reshape(-1), want.reshape(-1).astype(got.dtype), err_msg=name
                )
    tcp = store[TCP_POSE].reshape(len(storage), -1)
    np.testing.assert_allclose(read["stats/observation.tcp_pose/mean"], tcp.mean(0), atol=1e-6)
    np.testing.assert_allclose(read["stats/observation.tcp_pose/max"], tcp.max(0), atol=1e-6)
    assert read["stats/observation.tcp_pose/count"].tolist() == [len(storage)]
    assert read["stats/observation.images.front/q50"].shape == (3, 1, 1)
    for stat in ("q01", "q10", "q50", "q90", "q99"):
        assert read[f"stats/{JOINT_POS_NAME}/{stat}"].shape == (14,)
    # delta_timestamps windows: in-episode frames exact, frames past an end padded
    action = store["action"]
    np.testing.assert_allclose(read["window/0/action"], action[0:3])
    assert not read["window/0/action_is_pad"].any()
    assert read["window/0/observation.tcp_pose_is_pad"].tolist() == [True, False]
    last = len(storage) - 1
    assert read[f"window/{last}/action_is_pad"].tolist() == [False, True, True]
    np.testing.assert_allclose(read[f"window/{last}/action"][0], action[last])


JOINT_POS_NAME = "observation.joint_pos"


def episodes_file(path: Path, features: dict, episodes: list[dict[str, np.ndarray]]) -> Path:
    arrays = {"features": json.dumps(features), "fps": 50, "task": "Lift the ball."}
    for e, episode in enumerate(episodes):
        arrays.update({f"{e}/{k}": v for k, v in episode.items()})
    np.savez(path, **arrays)
    return path


def test_a_dataset_lerobot_writes_imports_through_a_mapping_file(
    lerobot, image_lift_ball_store, tmp_path
):
    storage = ZarrStorage(image_lift_ball_store)
    store = store_frames(storage)
    n = len(storage)
    state = np.concatenate([store[JOINT_POS], store[GRIPPER]], axis=1)  # 14 joints, 2 grippers
    command = np.concatenate([store[JOINT_COMMAND], store[GRIPPER_COMMAND]], axis=1)
    features = {
        "observation.state": {"dtype": "float32", "shape": [16], "names": None},
        "observation.velocity": {"dtype": "float32", "shape": [14], "names": None},
        "action": {"dtype": "float32", "shape": [16], "names": None},
        "observation.images.front": {
            "dtype": "video",
            "shape": [64, 64, 3],
            "names": ["height", "width", "channels"],
        },
    }
    episodes = []
    for e in range(storage.n_episodes):
        start, stop = storage.episode_bounds(e)
        rows = slice(start, stop)
        episodes.append(
            {
                "observation.state": state[rows],
                "observation.velocity": store[JOINT_VEL][rows],
                "action": command[rows],
                # 4x the store's 16 px (LeRobot's AV1 encoder refuses tiny frames); the
                # mapping's image_size brings them back
                "observation.images.front": store["rgb/front"][rows].repeat(4, 1).repeat(4, 2),
            }
        )
    written = tmp_path / "written"
    run_client(lerobot, "write", written, episodes_file(tmp_path / "in.npz", features, episodes))

    mapping_file = tmp_path / "panda.yaml"
    mapping_file.write_text(
        "robot: panda\n"
        f"joint_pos: {{column: observation.state, indices: {list(range(14))}}}\n"
        "gripper: {column: observation.state, indices: [14, 15]}\n"
        "gripper_command: {column: action, indices: [14, 15]}\n"
        "joint_vel: observation.velocity\n"
        "images: {front: observation.images.front}\n"
        "image_size: 16\n"
        "task: lift_ball\n"
    )
    report = import_lerobot(
        written, tmp_path / "in.zarr", mapping=LeRobotMapping.from_file(mapping_file)
    )
    assert report.imported == storage.n_episodes and report.failed == {}
    back = ZarrStorage(tmp_path / "in.zarr")
    assert len(back) == n and back.attributes["task"] == "lift_ball"
    got = store_frames(back)
    position_error = np.linalg.norm(got[TCP_POSE][..., :3] - store[TCP_POSE][..., :3], axis=-1)
    assert position_error.max() < 1e-3
    for e in range(storage.n_episodes):
        start, stop = storage.episode_bounds(e)
        rows = slice(start, stop)
        want = discover_keyframes(
            store[JOINT_VEL][rows],
            store[JOINT_POS][rows],
            store[GRIPPER_COMMAND][rows],
            KeyframeRule(),
        )
        np.testing.assert_array_equal(back.keyframes(e) - back.episode_bounds(e)[0], want)
    error = np.abs(got["rgb/front"].astype(np.int16) - store["rgb/front"]).mean()
    print(f"LeRobot's AV1 at 64 px, imported at 16 px: {error:.1f} grey levels")
    assert error < 12


def test_lerobot_appends_an_episode_to_an_export_and_it_imports_back(
    lerobot, image_lift_ball_store, tmp_path
):
    root = export_lerobot(image_lift_ball_store, tmp_path / "export")
    folder = LeRobotFolder(root)
    storage = ZarrStorage(image_lift_ball_store)
    store = store_frames(storage)
    start, stop = storage.episode_bounds(0)
    episode = {}
    for path, name in folder.own["names"].items():
        values = store[path][start:stop]
        feature = folder.features[name]
        episode[name] = values if feature["dtype"] == "video" else values.reshape(stop - start, -1)
        if feature["dtype"] != "video" and feature["shape"] == (1,):
            episode[name] = values.reshape(stop - start, 1)
    added = episodes_file(tmp_path / "append.npz", {}, [episode])
    counts = json.loads(run_client(lerobot, "append", root, added).strip().splitlines()[-1])
    assert counts == {"episodes": storage.n_episodes + 1, "frames": len(storage) + stop - start}
    run_client(lerobot, "read", root, tmp_path / "reread.npz", "pyav")

    report = import_lerobot(root, tmp_path / "back.zarr")
    assert report.imported == storage.n_episodes + 1 and report.failed == {}
    back = ZarrStorage(tmp_path / "back.zarr")
    got = store_frames(back)
    for path, values in store.items():
        if not path.startswith("rgb/"):
            np.testing.assert_array_equal(got[path][: len(storage)], values, err_msg=path)
            np.testing.assert_array_equal(
                got[path][len(storage) :], values[start:stop], err_msg=path
            )
    np.testing.assert_array_equal(back.keyframes()[: len(storage.keyframes())], storage.keyframes())
    rule = KeyframeRule(**storage.attributes.get("keyframe_rule", {}))
    want = discover_keyframes(
        store[JOINT_VEL][start:stop],
        store[JOINT_POS][start:stop],
        store[GRIPPER_COMMAND][start:stop],
        rule,
    )
    appended = storage.n_episodes
    np.testing.assert_array_equal(back.keyframes(appended) - back.episode_bounds(appended)[0], want)
    assert back.episode_seeds[appended] == -1
    assert back.episode_seeds[:appended].tolist() == storage.episode_seeds.tolist()
