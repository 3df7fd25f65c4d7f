"""`export_lerobot`: a demonstration store -> a LeRobot dataset folder (format v3.0).

Every store key becomes a per-frame feature (`kstar_rl.data.lerobot.names`): numeric arrays as
parquet columns, exact in their own dtype; RGB cameras as mp4 videos, episodes back to back
per file. What LeRobot has no place for travels in ``info.json["kstar_rl"]`` (the store's
attributes and key names) and in extra columns of ``meta/episodes`` (each episode's env seed
and keyframes), so `import_lerobot` restores the store exactly, videos apart (lossy). The
folder is written under ``<root>.partial`` and renamed when complete: a crash leaves no
half dataset where a reader would look.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import torch

from kstar_rl.data import layout
from kstar_rl.data.lerobot.folder import INFO_PATH, require_pyarrow
from kstar_rl.data.lerobot.names import is_video, lerobot_name
from kstar_rl.data.lerobot.video import DEFAULT_CODEC, VideoEncoder
from kstar_rl.data.zarr_storage import ZarrStorage

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder, LeRobot's default
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
SEED_COLUMN = "kstar_rl/episode_seed"
KEYFRAMES_COLUMN = "kstar_rl/keyframes"  # frame indices within the episode


def _file_path(template: str, number: int, **names) -> str:
    return template.format(
        chunk_index=number // CHUNKS_SIZE, file_index=number % CHUNKS_SIZE, **names
    )


def _column(values: np.ndarray):
    """``[n, *shape]`` -> a parquet column: scalars, or one flat fixed-size list per frame
    (the feature's ``shape`` in info.json restores the frame shape)."""
    import pyarrow as pa

    if values.ndim == 1:
        return pa.array(values)
    flat = np.ascontiguousarray(values.reshape(len(values), -1))
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def _tasks_table(tasks: list[str]):
    """meta/tasks.parquet as LeRobot's pandas writes it: task_index, the task as the index."""
    import pyarrow as pa

    pandas = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    table = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": tasks}
    )
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas).encode()})


class _Statistics:
    """Running min / max / mean / std / count per feature (LeRobot's meta/stats.json);
    images per channel in [0, 1], as LeRobot normalises them."""

    def __init__(self):
        self.sums: dict[str, list] = {}

    def add(self, name: str, values: np.ndarray, image: bool = False) -> None:
        x = values.astype(np.float64)
        if image:
            x = x.reshape(-1, 3) / 255.0
        s = self.sums.get(name)
        part = [x.min(0), x.max(0), x.sum(0), (x * x).sum(0), len(x)]
        if s is None:
            self.sums[name] = part
        else:
            s[0], s[1] = np.minimum(s[0], part[0]), np.maximum(s[1], part[1])
            s[2], s[3], s[4] = s[2] + part[2], s[3] + part[3], s[4] + part[4]

    def as_json(self) -> dict:
        out = {}
        for name, (lo, hi, total, squares, count) in self.sums.items():
            mean = total / count
            std = np.sqrt(np.maximum(squares / count - mean * mean, 0.0))
            shape = (3, 1, 1) if name.startswith("observation.images.") else np.shape(mean)
            out[name] = {
                k: np.reshape(v, shape).tolist()
                for k, v in (("min", lo), ("max", hi), ("mean", mean), ("std", std))
            }
            out[name]["count"] = [int(count)]
        return out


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
    fps = float(attributes["control_rate"])
    task = attributes.get("instruction") or attributes["task"]
    paths = [layout.key_to_path(k) for k in storage.keys]
    names = {p: lerobot_name(p) for p in paths}
    statistics = _Statistics()
    episode_rows: list[dict] = []
    encoders: dict[str, VideoEncoder] = {}
    tables: list = []
    features: dict[str, dict] = {}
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
        columns = {}
        row = {
            "episode_index": episode,
            "tasks": [task],
            "length": length,
            "data/chunk_index": file_number // CHUNKS_SIZE,
            "data/file_index": file_number % CHUNKS_SIZE,
            "dataset_from_index": offset,
            "dataset_to_index": offset + length,
        }
        for path in paths:
            values = frames.get(layout.path_to_key(path)).numpy()
            name = names[path]
            if is_video(path):
                if name not in encoders:
                    video_file = partial / _file_path(VIDEO_PATH, file_number, video_key=name)
                    encoders[name] = VideoEncoder(video_file, fps, codec)
                encoders[name].write(values)
                row[f"videos/{name}/chunk_index"] = file_number // CHUNKS_SIZE
                row[f"videos/{name}/file_index"] = file_number % CHUNKS_SIZE
                row[f"videos/{name}/from_timestamp"] = frames_in_file / fps
                row[f"videos/{name}/to_timestamp"] = (frames_in_file + length) / fps
                statistics.add(name, values, image=True)
                features.setdefault(name, _video_feature(values.shape[1:], fps, codec))
            else:
                columns[name] = _column(values)
                statistics.add(name, values)
                shape = list(values.shape[1:]) or [1]
                features.setdefault(name, {"dtype": str(values.dtype), "shape": shape})
        frame_index = np.arange(length, dtype=np.int64)
        columns.update(
            timestamp=pa.array((frame_index / fps).astype(np.float32)),
            frame_index=pa.array(frame_index),
            episode_index=pa.array(np.full(length, episode, dtype=np.int64)),
            index=pa.array(offset + frame_index),
            task_index=pa.array(np.zeros(length, dtype=np.int64)),
        )
        tables.append(pa.table(columns))
        row[SEED_COLUMN] = int(storage.episode_seeds[episode])
        row[KEYFRAMES_COLUMN] = (storage.keyframes(episode) - start).tolist()
        episode_rows.append(row)
        offset += length
        frames_in_file += length
    flush(file_number)
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}
    episodes_file = partial / EPISODES_PATH
    episodes_file.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episode_rows), episodes_file)
    pq.write_table(_tasks_table([task]), partial / "meta" / "tasks.parquet")
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": attributes["robot"],
        "total_episodes": storage.n_episodes,
        "total_frames": offset,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{storage.n_episodes}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
        "kstar_rl": {"attributes": attributes, "names": names},
    }
    (partial / INFO_PATH).write_text(json.dumps(info, indent=2))
    (partial / "meta" / "stats.json").write_text(json.dumps(statistics.as_json()))
    if root.exists():
        shutil.rmtree(root)
    os.replace(partial, root)
    return root


def _video_feature(shape: tuple[int, ...], fps: float, codec: str) -> dict:
    height, width, channels = (int(s) for s in shape)
    return {
        "dtype": "video",
        "shape": [height, width, channels],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height,
            "video.width": width,
            "video.codec": codec,
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": channels,
            "has_audio": False,
        },
    }
