"""`export_lerobot`: a demonstration store -> a LeRobot dataset folder (format v3.0).

The folder is LeRobot's by LeRobot's own reading and writing (`lerobot.datasets`, checked by
tests/data/test_lerobot_package.py): numeric keys become one-dimensional parquet features with
named elements (`kstar_rl.data.lerobot.names`), RGB cameras mp4 videos with episodes back to back
per file, integer fps, LeRobot's episode columns and statistics with its quantiles
(`kstar_rl.data.lerobot.stats`). What LeRobot has no place for (the store's attributes, key names
and frame shapes, each episode's env seed and keyframes) is in ``meta/kstar_rl.json``, a file
LeRobot neither reads nor rewrites, so the folder stays LeRobot's own after LeRobot appends to it
and `import_lerobot` still restores the store exactly, videos apart (lossy). The folder is
written under ``<root>.partial`` and renamed when complete: a crash leaves no half dataset where
a reader would look.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import torch

from kstar_rl.data import layout
from kstar_rl.data.lerobot.folder import INFO_PATH, OWN_PATH, require_pyarrow
from kstar_rl.data.lerobot.names import element_names, is_video, lerobot_name
from kstar_rl.data.lerobot.stats import as_lists, episode_statistics, pooled_statistics
from kstar_rl.data.lerobot.video import DEFAULT_CODEC, VideoEncoder, codec_name
from kstar_rl.data.zarr_storage import ZarrStorage
from kstar_rl.robots import make_robot

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder, LeRobot's default
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
FRAME_FEATURES = {  # LeRobot's bookkeeping columns, after the data features
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
FILE_SIZE_MB = {"data_files_size_in_mb": 100, "video_files_size_in_mb": 200}  # LeRobot's


def _file_path(template: str, number: int, **names) -> str:
    return template.format(
        chunk_index=number // CHUNKS_SIZE, file_index=number % CHUNKS_SIZE, **names
    )


def _column(values: np.ndarray):
    """``[n, *shape]`` -> a parquet column as LeRobot declares it: scalars for one value per
    frame, else one flat fixed-size list per frame."""
    import pyarrow as pa

    flat = np.ascontiguousarray(values.reshape(len(values), -1))
    if flat.shape[1] == 1:
        return pa.array(flat[:, 0])
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def _tasks_table(tasks: list[str]):
    """meta/tasks.parquet as LeRobot's pandas writes it: task_index, the task as the index."""
    import pyarrow as pa

    pandas = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas).encode()})


def _fps(control_rate) -> int:
    if not float(control_rate).is_integer():
        raise ValueError(
            f"LeRobot datasets have an integer fps; the store's control_rate is {control_rate}"
        )
    return int(control_rate)


def export_lerobot(
    store: str | os.PathLike | ZarrStorage,
    root: str | os.PathLike,
    *,
    codec: str = DEFAULT_CODEC,
    episodes_per_file: int = 100,
    overwrite: bool = False,
) -> Path:
    """Write ``store`` as a LeRobot v3.0 dataset at ``root``; returns the folder.

    Args:
        codec: the video encoder (PyAV name: ``libx264``, ``libsvtav1`` as LeRobot's default).
        episodes_per_file: episodes per data parquet and per video file.
        overwrite: replace a dataset already at ``root`` (otherwise an error).
    """
    pq = require_pyarrow()
    import pyarrow as pa

    storage = store if isinstance(store, ZarrStorage) else ZarrStorage(store)
    root = Path(root)
    if episodes_per_file < 1:
        raise ValueError(f"episodes_per_file must be >= 1, got {episodes_per_file}")
    if storage.n_episodes == 0:
        raise ValueError(f"{storage.store_path!r} has no episode to export")
    if root.exists() and not overwrite:
        raise FileExistsError(f"{os.fspath(root)!r} exists: pass overwrite=True to replace it")
    partial = root.with_name(root.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    attributes = storage.attributes
    fps = _fps(attributes["control_rate"])
    robot = make_robot(attributes["robot"])
    task = attributes.get("instruction") or attributes["task"]
    paths = [layout.key_to_path(k) for k in storage.keys]
    names = {p: lerobot_name(p) for p in paths}
    features: dict[str, dict] = {}
    shapes: dict[str, list[int]] = {}
    episode_rows: list[dict] = []
    own_episodes: list[dict] = []
    statistics: dict[str, list] = {}
    encoders: dict[str, VideoEncoder] = {}
    tables: list = []
    file_number, frames_in_file, offset = 0, 0, 0

    def flush(number: int) -> None:
        for encoder in encoders.values():
            encoder.close()
        encoders.clear()
        if tables:
            data_file = partial / _file_path(DATA_PATH, number)
            data_file.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(tables), data_file)
            tables.clear()

    for episode in range(storage.n_episodes):
        if episode and episode % episodes_per_file == 0:
            flush(file_number)
            file_number, frames_in_file = file_number + 1, 0
        start, stop = storage.episode_bounds(episode)
        length = stop - start
        frames = storage.get(torch.arange(start, stop))
        columns, spans, episode_stats = {}, {}, {}
        for path in paths:
            values = frames.get(layout.path_to_key(path)).numpy()
            name = names[path]
            if is_video(path):
                if name not in encoders:
                    video_file = partial / _file_path(VIDEO_PATH, file_number, video_key=name)
                    encoders[name] = VideoEncoder(video_file, fps, codec)
                encoders[name].write(values)
                spans[f"videos/{name}/chunk_index"] = file_number // CHUNKS_SIZE
                spans[f"videos/{name}/file_index"] = file_number % CHUNKS_SIZE
                spans[f"videos/{name}/from_timestamp"] = frames_in_file / fps
                spans[f"videos/{name}/to_timestamp"] = (frames_in_file + length) / fps
                episode_stats[name] = episode_statistics(values, image=True)
                features.setdefault(name, _video_feature(values.shape[1:], fps))
            else:
                columns[name] = _column(values)
                episode_stats[name] = episode_statistics(values)
                shape = tuple(values.shape[1:])
                shapes.setdefault(name, list(shape))
                features.setdefault(
                    name,
                    {
                        "dtype": str(values.dtype),
                        "shape": [int(np.prod(shape, dtype=np.int64))],
                        "names": element_names(path, shape, robot.joint_names, robot.arm_names),
                    },
                )
        frame_index = np.arange(length, dtype=np.int64)
        bookkeeping = {
            "timestamp": (frame_index / fps).astype(np.float32),
            "frame_index": frame_index,
            "episode_index": np.full(length, episode, dtype=np.int64),
            "index": offset + frame_index,
            "task_index": np.zeros(length, dtype=np.int64),
        }
        for name, values in bookkeeping.items():
            columns[name] = pa.array(values)
            episode_stats[name] = episode_statistics(values)
        tables.append(pa.table(columns))
        row = {
            "episode_index": episode,
            "tasks": [task],
            "length": length,
            "data/chunk_index": file_number // CHUNKS_SIZE,
            "data/file_index": file_number % CHUNKS_SIZE,
            "dataset_from_index": offset,
            "dataset_to_index": offset + length,
            **spans,
        }
        for name in [*features, *bookkeeping]:
            statistics.setdefault(name, []).append(episode_stats[name])
            for stat, value in as_lists(episode_stats[name]).items():
                row[f"stats/{name}/{stat}"] = value
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        episode_rows.append(row)
        own_episodes.append(
            {
                "seed": int(storage.episode_seeds[episode]),
                "keyframes": (storage.keyframes(episode) - start).tolist(),
            }
        )
        offset += length
        frames_in_file += length
    flush(file_number)
    for name, dtype in FRAME_FEATURES.items():
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    for name, feature in features.items():
        if feature["dtype"] == "video":
            video_file = partial / _file_path(VIDEO_PATH, 0, video_key=name)
            feature["info"]["video.codec"] = codec_name(video_file)
    episodes_file = partial / EPISODES_PATH
    episodes_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), episodes_file)
    pq.write_table(_tasks_table([task]), partial / "meta" / "tasks.parquet")
    info = {
        "codebase_version": CODEBASE_VERSION,
        "fps": fps,
        "features": features,
        "total_episodes": storage.n_episodes,
        "total_frames": offset,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        **FILE_SIZE_MB,
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "robot_type": attributes["robot"],
        "splits": {"train": f"0:{storage.n_episodes}"},
    }
    own = {"attributes": attributes, "names": names, "shapes": shapes, "episodes": own_episodes}
    (partial / INFO_PATH).write_text(json.dumps(info, indent=4))
    (partial / OWN_PATH).write_text(json.dumps(own))
    pooled = {name: as_lists(pooled_statistics(s)) for name, s in statistics.items()}
    (partial / "meta" / "stats.json").write_text(json.dumps(pooled, indent=4))
    if root.exists():
        shutil.rmtree(root)
    os.replace(partial, root)
    return root


def _video_feature(shape: tuple[int, ...], fps: int) -> dict:
    """A camera's feature; ``video.codec`` is filled from the written file."""
    height, width, channels = (int(s) for s in shape)
    return {
        "dtype": "video",
        "shape": [height, width, channels],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height,
            "video.width": width,
            "video.codec": None,
            "video.pix_fmt": "yuv420p",
            "video.fps": fps,
            "video.channels": channels,
            "has_audio": False,
            "is_depth_map": False,
        },
    }
