"""LeRobot's dataset format both ways: a store exported and imported back (numbers exact,
videos close), and a foreign LeRobot v2.1 dataset written here with pyarrow and PyAV (no Hub)
imported through a mapping, its TCP poses and keyframes computed, then trained on."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_image import tiny_image_settings

from kstar_rl.data import ZarrStorage
from kstar_rl.data.lerobot import (
    ColumnSlice,
    LeRobotFolder,
    LeRobotFormatError,
    LeRobotMapping,
    export_lerobot,
    import_lerobot,
)
from kstar_rl.keys import ACTION, GRIPPER, GRIPPER_COMMAND, JOINT_POS, JOINT_VEL, TCP_POSE
from kstar_rl.training import train

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")

SIZE = 16
OPEN_WIDTH = 0.04  # the foreign dataset's gripper unit: finger gap in metres


def everything(storage: ZarrStorage) -> dict:
    frames = storage.get(torch.arange(len(storage)))
    return {key: frames.get(key).numpy() for key in storage.keys}


@pytest.fixture(scope="module")
def source(image_lift_ball_store):
    """Two lift_ball demonstrations with 16 px RGB-D cameras (the shared session store)."""
    return image_lift_ball_store


def test_a_store_exported_and_imported_back_is_the_same_store(source, tmp_path):
    root = export_lerobot(source, tmp_path / "dataset", episodes_per_file=1)
    folder = LeRobotFolder(root)
    assert folder.info["codebase_version"] == "v3.0" and folder.fps == 50
    assert folder.tasks == {0: "Lift the ball."}
    assert sorted(folder.video_keys) == ["observation.images.front", "observation.images.overhead"]
    # one-dimensional features with named elements; the frame shape kept for the importer
    assert folder.shape("observation.tcp_pose") == (14,)
    assert folder.features["observation.tcp_pose"]["names"][:4] == [
        "left.x",
        "left.y",
        "left.z",
        "left.qw",
    ]
    assert folder.own["shapes"]["observation.tcp_pose"] == [2, 7]
    assert isinstance(folder.info["fps"], int) and "kstar_rl" not in folder.info
    front = folder.features["observation.images.front"]["info"]
    assert front["video.codec"] == "h264" and front["is_depth_map"] is False
    assert [e.length for e in folder.episodes] == np.diff(
        [0, *ZarrStorage(source).episode_ends]
    ).tolist()
    assert (root / "data/chunk-000/file-001.parquet").is_file()  # one episode per file
    stats = json.loads((root / "meta/stats.json").read_text())
    assert np.array(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)
    assert np.array(stats["observation.tcp_pose"]["q99"]).shape == (14,)
    assert np.array(stats["timestamp"]["q50"]).shape == (1,)
    row = folder.episodes[0].row
    assert row["meta/episodes/chunk_index"] == 0 and np.shape(row["stats/action/q10"]) == (16,)
    with pytest.raises(FileExistsError, match="overwrite"):
        export_lerobot(source, root)

    report = import_lerobot(root, tmp_path / "back.zarr")
    assert report.imported == 2 and report.failed == {}
    original, back = ZarrStorage(source), ZarrStorage(tmp_path / "back.zarr")
    assert sorted(map(str, back.keys)) == sorted(map(str, original.keys))
    a, b = everything(original), everything(back)
    for key, values in a.items():
        assert b[key].dtype == values.dtype and b[key].shape == values.shape, key
        if key[0] == "rgb":  # lossy video: close, not equal
            error = np.abs(b[key].astype(np.int16) - values).mean()
            assert error < 12, (key, error)
        else:
            np.testing.assert_array_equal(b[key], values, err_msg=str(key))
    np.testing.assert_array_equal(back.keyframes(), original.keyframes())
    np.testing.assert_array_equal(back.episode_seeds, original.episode_seeds)
    for name in ("robot", "task", "instruction", "control_rate", "keyframe_rule"):
        assert back.attributes[name] == original.attributes[name]


def write_foreign_v21(source: str, root, with_velocity: bool) -> None:
    """A LeRobot v2.1 dataset as LeRobot's ALOHA converters lay one out (per arm: joints then
    gripper in ``observation.state`` and ``action``; one parquet and one mp4 per episode),
    from the source store's recorded frames, written with pyarrow and PyAV only."""
    storage = ZarrStorage(source)
    data = everything(storage)
    (root / "meta").mkdir(parents=True)
    episodes, offset = [], 0
    for episode in range(storage.n_episodes):
        start, stop = storage.episode_bounds(episode)
        joints = data[JOINT_POS][start:stop].reshape(-1, 2, 7)
        state = np.concatenate([joints, data[GRIPPER][start:stop, :, None] * OPEN_WIDTH], -1)
        action = np.concatenate(
            [joints, data[GRIPPER_COMMAND][start:stop, :, None] * OPEN_WIDTH], -1
        )
        n = stop - start
        columns = {
            "observation.state": state.reshape(n, 16).tolist(),
            "action": action.reshape(n, 16).tolist(),
            "timestamp": (np.arange(n) / 50).astype(np.float32),
            "frame_index": np.arange(n),
            "episode_index": np.full(n, episode),
            "index": offset + np.arange(n),
            "task_index": np.zeros(n, dtype=np.int64),
        }
        if with_velocity:
            columns["observation.velocity"] = data[JOINT_VEL][start:stop].tolist()
        file = root / f"data/chunk-000/episode_{episode:06d}.parquet"
        file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(columns), file)
        video = root / f"videos/chunk-000/observation.images.cam_high/episode_{episode:06d}.mp4"
        video.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(video), mode="w") as container:
            stream = container.add_stream("libx264", rate=50)
            stream.height, stream.width, stream.pix_fmt = SIZE, SIZE, "yuv420p"
            for image in data[("rgb", "front")][start:stop]:
                container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
            container.mux(stream.encode())
        episodes.append({"episode_index": episode, "tasks": ["Lift the ball."], "length": n})
        offset += n
    features = {
        "observation.state": {"dtype": "float32", "shape": [16]},
        "action": {"dtype": "float32", "shape": [16]},
        "observation.images.cam_high": {"dtype": "video", "shape": [SIZE, SIZE, 3]},
        **{k: {"dtype": "int64", "shape": [1]} for k in ("frame_index", "episode_index")},
    }
    if with_velocity:
        features["observation.velocity"] = {"dtype": "float32", "shape": [14]}
    info = {
        "codebase_version": "v2.1",
        "fps": 50,
        "chunks_size": 1000,
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": (
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        ),
        "features": features,
    }
    (root / "meta/info.json").write_text(json.dumps(info))
    lines = "\n".join(json.dumps(e) for e in episodes)
    (root / "meta/episodes.jsonl").write_text(lines)
    (root / "meta/tasks.jsonl").write_text(json.dumps({"task_index": 0, "task": "Lift the ball."}))


def panda_mapping(with_velocity: bool) -> LeRobotMapping:
    return LeRobotMapping(
        robot="panda",
        joint_pos=ColumnSlice("observation.state", (*range(0, 7), *range(8, 15))),
        gripper=ColumnSlice("observation.state", (7, 15)),
        gripper_range=(0.0, OPEN_WIDTH),
        gripper_command=ColumnSlice("action", (7, 15)),
        joint_vel=ColumnSlice("observation.velocity") if with_velocity else None,
        images={"front": "observation.images.cam_high"},
        task="lift_ball",
    )


def test_a_foreign_dataset_imports_with_fk_poses_and_keyframes_and_trains(source, tmp_path):
    write_foreign_v21(source, tmp_path / "foreign", with_velocity=True)
    with pytest.raises(ValueError, match="LeRobotMapping"):
        import_lerobot(tmp_path / "foreign", tmp_path / "refused.zarr")
    store = tmp_path / "imported.zarr"
    report = import_lerobot(tmp_path / "foreign", store, mapping=panda_mapping(True))
    assert report.imported == 2 and report.failed == {}
    original, imported = ZarrStorage(source), ZarrStorage(store)
    a, b = everything(original), everything(imported)
    assert imported.attributes["instruction"] == "Lift the ball."
    # the library's FK of the joints against the TCP poses MuJoCo reported while recording:
    # MuJoCo's site poses are those before the step's integration, one 2 ms physics step
    # behind the joints, so they agree to 1e-5 only where the arms are still
    still = np.abs(a[JOINT_VEL]).max(axis=1) < 0.01
    assert still.sum() > 100
    np.testing.assert_allclose(b[TCP_POSE][still], a[TCP_POSE][still], atol=2e-5)
    np.testing.assert_allclose(b[TCP_POSE], a[TCP_POSE], atol=2e-3)
    np.testing.assert_allclose(b[GRIPPER], a[GRIPPER], atol=1e-6)
    np.testing.assert_array_equal(b[GRIPPER_COMMAND], a[GRIPPER_COMMAND])
    # the same joints, velocities and gripper commands give the same keyframes
    np.testing.assert_array_equal(imported.keyframes(), original.keyframes())
    # the action toward each keyframe is the pose reached there, close to what was commanded
    # (episodes end at success, before their last command is reached: those are left out)
    keyframes = imported.keyframes()
    np.testing.assert_array_equal(b[ACTION][keyframes][:, :3], b[TCP_POSE][keyframes][:, 0, :3])
    reached_keyframes = np.setdiff1d(keyframes, imported.episode_ends - 1)
    commanded = a[ACTION][reached_keyframes - 8].reshape(-1, 2, 8)[..., :3]
    reached = b[ACTION][reached_keyframes].reshape(-1, 2, 8)[..., :3]
    assert np.abs(commanded - reached).max() < 0.02
    assert np.abs(b[("rgb", "front")].astype(np.int16) - a[("rgb", "front")]).mean() < 12

    # without a velocity column the importer differentiates the joints: keyframes within frames
    write_foreign_v21(source, tmp_path / "no_velocity", with_velocity=False)
    import_lerobot(tmp_path / "no_velocity", tmp_path / "fd.zarr", mapping=panda_mapping(False))
    differentiated = ZarrStorage(tmp_path / "fd.zarr")
    for episode in range(2):
        found, recorded = differentiated.keyframes(episode), original.keyframes(episode)
        assert len(found) == len(recorded)
        assert np.abs(found - recorded).max() <= 3

    tiny_vision = dict(
        image_size=SIZE, patch_size=8, hidden=16, layers=1, heads=2, mlp=32, shift=2,
        cameras=["front"], use_depth=False,
    )  # fmt: skip
    model = {
        "denoiser_hidden": 64,
        "state_hidden": 32,
        "fusion_hidden": 64,
        "graph_hidden": 16,
        "joint_head_hidden": 64,
        "use_language": False,
        "vision": tiny_vision,
    }
    result = train(tiny_image_settings(str(store), tmp_path / "run", model, eval_videos=0))
    losses = [value for _, value in result["losses"]]
    assert len(losses) == 3 and np.all(np.isfinite(losses))


def test_a_bad_episode_is_recorded_and_the_others_import(source, tmp_path):
    write_foreign_v21(source, tmp_path / "foreign", with_velocity=True)
    (tmp_path / "foreign/data/chunk-000/episode_000000.parquet").unlink()
    report = import_lerobot(tmp_path / "foreign", tmp_path / "s.zarr", mapping=panda_mapping(True))
    assert report.imported == 1 and list(report.failed) == [0]
    assert "no data file" in report.failed[0]
    stored = ZarrStorage(tmp_path / "s.zarr").attributes["import"]["failed_episodes"]
    assert list(stored) == ["0"]
    with pytest.raises(LeRobotFormatError, match=r"info\.json"):
        LeRobotFolder(tmp_path)
    with pytest.raises(IndexError, match="out of range"):
        bad = LeRobotMapping(
            robot="panda",
            joint_pos=ColumnSlice("observation.state", tuple(range(20))),
            gripper=ColumnSlice("observation.state", (7, 15)),
        )
        bad.joint_pos.read({"observation.state": np.zeros((3, 16))})


@pytest.mark.slow  # a recipe subprocess; the functions it calls are tested above
def test_the_recipe_imports_an_exported_dataset(source, tmp_path):
    recipe = Path(__file__).parents[2] / "recipes" / "lerobot.py"
    dataset, back = export_lerobot(source, tmp_path / "dataset"), tmp_path / "back.zarr"
    done = subprocess.run(
        [sys.executable, str(recipe), f"dataset={dataset}", f"store={back}"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 episodes imported, 0 failed" in done.stdout
    np.testing.assert_array_equal(ZarrStorage(back).keyframes(), ZarrStorage(source).keyframes())


def test_pooled_statistics_are_the_statistics_of_all_frames():
    """The dataset's statistics pooled from the episodes' (as LeRobot's writer pools them when
    it appends) equal those of the frames taken together; quantiles are count-weighted."""
    from kstar_rl.data.lerobot.stats import episode_statistics, pooled_statistics

    rng = np.random.default_rng(0)
    episodes = [rng.normal(i, 1 + i, size=(n, 5)) for i, n in enumerate((30, 70, 11))]
    pooled = pooled_statistics([episode_statistics(e) for e in episodes])
    everything = np.concatenate(episodes)
    direct = episode_statistics(everything)
    for name in ("min", "max", "mean", "std", "count"):
        np.testing.assert_allclose(pooled[name], direct[name], rtol=1e-12, err_msg=name)
    weights = np.array([30, 70, 11]) / 111
    q50 = sum(w * np.quantile(e, 0.5, axis=0) for w, e in zip(weights, episodes, strict=True))
    np.testing.assert_allclose(pooled["q50"], q50)
    frames = rng.integers(0, 256, size=(4, 8, 8, 3), dtype=np.uint8)
    image = episode_statistics(frames, image=True)
    assert image["mean"].shape == (3, 1, 1) and image["count"].tolist() == [4]
    np.testing.assert_allclose(image["max"].ravel(), frames.reshape(-1, 3).max(0) / 255)


def test_a_mapping_file_names_what_is_wrong(tmp_path):
    """Mappings without Python: a YAML file or a shipped preset, refused by name when wrong."""
    aloha = LeRobotMapping.from_file("aloha")
    assert aloha.joint_pos.indices == (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12)
    assert aloha.images == {"top": "observation.images.top"}
    assert LeRobotMapping.aloha(cameras=("top", "left")).images["left"] == "observation.images.left"
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: panda\njoint_pos: observation.state\ngripper: x\ngrippers: y\n")
    with pytest.raises(ValueError, match=r"bad.yaml: unknown mapping fields \['grippers'\]"):
        LeRobotMapping.from_file(bad)
    bad.write_text("robot: panda\ngripper: {column: x, index: [1]}\n")
    with pytest.raises(ValueError, match=r"a mapping needs \['joint_pos'\]"):
        LeRobotMapping.from_file(bad)
    bad.write_text("robot: panda\njoint_pos: a\ngripper: {column: x, index: [1]}\n")
    with pytest.raises(ValueError, match=r"gripper: unknown keys \['index'\]"):
        LeRobotMapping.from_file(bad)
    with pytest.raises(FileNotFoundError, match=r"a preset: \['aloha'\]"):
        LeRobotMapping.from_file("alhoa")
