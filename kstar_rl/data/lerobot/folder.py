"""`LeRobotFolder`: read a LeRobot-format dataset directory (format v2.x and v3.x) episode by
episode, without the ``lerobot`` package.

The layout (LeRobot's ``meta/info.json`` names the paths)::

    meta/info.json            fps, features (dtype, shape), data_path / video_path templates
    meta/episodes/...parquet  v3: one row per episode (length, tasks, file indices, video spans)
    meta/episodes.jsonl       v2: one line per episode (episode_index, tasks, length)
    meta/tasks.parquet|jsonl  task strings by task_index
    data/...parquet           one row per frame: numeric columns, episode_index, frame_index
    videos/...mp4             one file per camera and file group (v3) or episode (v2)

TorchRL's ``LeRobotExperienceReplay`` reads the same format, but only through a Hub download
(``snapshot_download``) and the ``datasets`` package, and decodes video with torchcodec; this
reader takes a local folder, needs pyarrow and PyAV only, and hands whole episodes to the
importer, which must see every frame of an episode to find its keyframes.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kstar_rl.data.lerobot.video import decode_frames

INFO_PATH = "meta/info.json"
OWN_PATH = "meta/kstar_rl.json"  # what `export_lerobot` keeps beside LeRobot's metadata
FRAME_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


class LeRobotFormatError(ValueError):
    """A folder that is not a readable LeRobot dataset, named with what is wrong."""


def require_pyarrow():
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet as pq
    except ImportError as error:  # pragma: no cover - the extra is installed in CI
        raise ImportError(
            "LeRobot datasets need pyarrow: pip install 'kstar-rl[lerobot]'"
        ) from error
    return pq


def column_to_numpy(column, shape: tuple[int, ...]) -> np.ndarray:
    """A parquet column (scalars, or lists nested any depth) -> ``[n, *shape]`` array."""
    import pyarrow as pa
    import pyarrow.compute as pc

    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(column)
    while (
        pa.types.is_list(column.type)
        or pa.types.is_fixed_size_list(column.type)
        or (pa.types.is_large_list(column.type))
    ):
        column = pc.list_flatten(column)
    values = column.to_numpy(zero_copy_only=False)
    frame = tuple(shape) if tuple(shape) != (1,) or len(values) != n else ()
    return values.reshape((n, *frame))


@dataclass(frozen=True)
class EpisodeInfo:
    index: int
    length: int
    tasks: tuple[str, ...]
    row: dict[str, Any]  # the whole metadata row (v3 file indices, video spans, extras)


class LeRobotFolder:
    """A LeRobot dataset directory, read episode by episode.

    Args:
        root: the dataset folder (the one holding ``meta/info.json``).
    """

    def __init__(self, root: str | os.PathLike):
        self.pq = require_pyarrow()
        self.root = Path(root)
        info_file = self.root / INFO_PATH
        if not info_file.is_file():
            raise LeRobotFormatError(
                f"{os.fspath(root)!r} is not a LeRobot dataset: no {INFO_PATH}"
            )
        self.info = json.loads(info_file.read_text())
        for field in ("fps", "features", "data_path"):
            if field not in self.info:
                raise LeRobotFormatError(f"{info_file} lacks {field!r}")
        version = str(self.info.get("codebase_version", "v3.0")).lstrip("v")
        self.major_version = int(version.split(".")[0])
        if self.major_version not in (2, 3):
            raise LeRobotFormatError(
                f"{info_file}: codebase_version {self.info.get('codebase_version')!r} is not "
                "2.x or 3.x"
            )
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict] = self.info["features"]
        self.own = self._load_own()
        self.tasks = self._load_tasks()
        self.episodes = self._load_episodes()
        self._cache: dict[str, tuple[Path, Any]] = {}

    # -- metadata --------------------------------------------------------------------------
    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") == "video"]

    @property
    def numeric_keys(self) -> list[str]:
        """Per-frame numeric features, the frame bookkeeping columns excluded."""
        return [
            k
            for k, f in self.features.items()
            if f.get("dtype") not in ("video", "image", "string") and k not in FRAME_COLUMNS
        ]

    def shape(self, key: str) -> tuple[int, ...]:
        if key not in self.features:
            raise KeyError(f"{self.root} has no feature {key!r} (have {sorted(self.features)})")
        return tuple(int(s) for s in self.features[key].get("shape", (1,)))

    def _load_own(self) -> dict | None:
        """``meta/kstar_rl.json`` of an export (or, from exports before it, ``info["kstar_rl"]``);
        None for a dataset this library did not write."""
        own_file = self.root / OWN_PATH
        if own_file.is_file():
            return json.loads(own_file.read_text())
        return self.info.get("kstar_rl")

    def _load_tasks(self) -> dict[int, str]:
        meta = self.root / "meta"
        if (meta / "tasks.parquet").exists():
            out = {}
            for row in self.pq.read_table(meta / "tasks.parquet").to_pylist():
                text = row.get("task", row.get("__index_level_0__"))
                out[int(row["task_index"])] = str(text)
            return out
        if (meta / "tasks.jsonl").exists():
            rows = [json.loads(line) for line in (meta / "tasks.jsonl").read_text().splitlines()]
            return {int(r["task_index"]): str(r["task"]) for r in rows if r}
        return {}

    def _load_episodes(self) -> list[EpisodeInfo]:
        meta = self.root / "meta"
        if (meta / "episodes").is_dir():
            rows = []
            for file in sorted((meta / "episodes").rglob("*.parquet")):
                rows.extend(self.pq.read_table(file).to_pylist())
        elif (meta / "episodes.jsonl").exists():
            lines = (meta / "episodes.jsonl").read_text().splitlines()
            rows = [json.loads(line) for line in lines if line.strip()]
        else:
            raise LeRobotFormatError(
                f"{self.root} has no episode metadata (meta/episodes/ or meta/episodes.jsonl)"
            )
        rows.sort(key=lambda r: int(r["episode_index"]))
        return [
            EpisodeInfo(int(r["episode_index"]), int(r["length"]), tuple(r.get("tasks") or ()), r)
            for r in rows
        ]

    # -- frames ----------------------------------------------------------------------------
    def _data_file(self, episode: EpisodeInfo) -> Path:
        template = self.info["data_path"]
        if self.major_version >= 3:
            return self.root / template.format(
                chunk_index=int(episode.row["data/chunk_index"]),
                file_index=int(episode.row["data/file_index"]),
            )
        chunk = episode.index // int(self.info.get("chunks_size", 1000))
        return self.root / template.format(episode_chunk=chunk, episode_index=episode.index)

    def _read_once(self, slot: str, path: Path, load):
        """``load(path)``, kept until ``slot`` (the data table, or one camera) reads another
        file: episodes are read in order and share files, so each file is read once."""
        held = self._cache.get(slot)
        if held is None or held[0] != path:
            self._cache[slot] = (path, load(path))
        return self._cache[slot][1]

    def _episode_rows(self, episode: EpisodeInfo):
        """The parquet rows of one episode, in frame order."""
        import pyarrow.compute as pc

        path = self._data_file(episode)
        if not path.is_file():
            raise LeRobotFormatError(f"episode {episode.index}: no data file {path}")
        table = self._read_once("data", path, self.pq.read_table)
        rows = table.filter(pc.equal(table["episode_index"], episode.index))
        if "frame_index" in rows.column_names:
            rows = rows.sort_by("frame_index")
        if rows.num_rows != episode.length:
            raise LeRobotFormatError(
                f"episode {episode.index}: {rows.num_rows} frames in {path}, metadata says "
                f"{episode.length}"
            )
        return rows

    def frames(self, episode: EpisodeInfo, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """Numeric columns of one episode, ``[length, *shape]`` each, in frame order."""
        rows = self._episode_rows(episode)
        wanted = (
            keys if keys is not None else [k for k in self.numeric_keys if k in rows.column_names]
        )
        out = {}
        for key in wanted:
            if key not in rows.column_names:
                raise KeyError(
                    f"episode {episode.index} has no column {key!r} (have {rows.column_names})"
                )
            out[key] = column_to_numpy(rows[key], self.shape(key))
        return out

    def video(self, episode: EpisodeInfo, key: str) -> np.ndarray:
        """One episode's frames of video feature ``key``: ``[length, H, W, 3]`` uint8."""
        if key not in self.video_keys:
            raise KeyError(f"{self.root} has no video feature {key!r} (have {self.video_keys})")
        template = self.info["video_path"]
        if self.major_version >= 3:
            path = self.root / template.format(
                video_key=key,
                chunk_index=int(episode.row[f"videos/{key}/chunk_index"]),
                file_index=int(episode.row[f"videos/{key}/file_index"]),
            )
            start = round(float(episode.row.get(f"videos/{key}/from_timestamp", 0)) * self.fps)
        else:
            chunk = episode.index // int(self.info.get("chunks_size", 1000))
            path = self.root / template.format(
                episode_chunk=chunk, video_key=key, episode_index=episode.index
            )
            start = 0
        decoded = self._read_once(key, path, decode_frames)
        frames = decoded[start : start + episode.length]
        if len(frames) != episode.length:
            raise LeRobotFormatError(
                f"episode {episode.index}: {path} holds frames {start}..{len(decoded)}, "
                f"the episode needs {episode.length} from {start}"
            )
        return frames

    def camera(self, episode: EpisodeInfo, key: str) -> np.ndarray:
        """One episode's frames of a video or image feature: ``[length, H, W, 3]`` uint8."""
        if key in self.video_keys:
            return self.video(episode, key)
        if self.features.get(key, {}).get("dtype") != "image":
            raise KeyError(f"{self.root}: {key!r} is not a video or image feature")
        import io

        from PIL import Image

        table = self._episode_rows(episode)
        cells = table[key].to_pylist()  # {"bytes": PNG/JPEG bytes, "path": ...} per frame
        return np.stack(
            [np.asarray(Image.open(io.BytesIO(c["bytes"])).convert("RGB")) for c in cells]
        )
