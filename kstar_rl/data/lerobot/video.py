"""MP4 frames in and out of a LeRobot dataset, through PyAV (an optional dependency).

LeRobot stores each camera as video, episodes back to back in one file (format v3) or one file
per episode (v2). Frames are encoded at the dataset's fps with ``yuv420p`` as LeRobot does, so
they are lossy (h264 at ``crf`` 18 keeps 64 px renders within a few grey levels; measured in
tests/data/test_lerobot.py) and every decoded frame is RGB ``uint8``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from fractions import Fraction

import numpy as np

DEFAULT_CODEC = "libx264"


def require_av():
    """PyAV, or an ImportError that says which extra installs it."""
    try:
        import av
    except ImportError as error:  # pragma: no cover - the extra is installed in CI
        raise ImportError("LeRobot videos need PyAV: pip install 'kstar-rl[lerobot]'") from error
    return av


class VideoEncoder:
    """An mp4 file written frame by frame (episodes are appended as they are read, so a
    file of many episodes never sits in memory); use as a context manager."""

    def __init__(
        self, path: str | os.PathLike, fps: float, codec: str = DEFAULT_CODEC, crf: int = 18
    ):
        self.av = require_av()
        self.path = os.fspath(path)
        os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
        self.container = self.av.open(self.path, mode="w")
        self.stream = self.container.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        self.stream.pix_fmt = "yuv420p"
        if codec in ("libx264", "h264"):
            self.stream.options = {"crf": str(crf)}
        self.count = 0

    def write(self, frames: Iterable[np.ndarray]) -> None:
        for frame in frames:
            frame = np.ascontiguousarray(frame, dtype=np.uint8)
            if frame.ndim != 3 or frame.shape[2] != 3:
                raise ValueError(f"video frames must be [H, W, 3] uint8, got {frame.shape}")
            if self.count == 0:
                self.stream.height, self.stream.width = frame.shape[:2]
            video_frame = self.av.VideoFrame.from_ndarray(frame, format="rgb24")
            for packet in self.stream.encode(video_frame):
                self.container.mux(packet)
            self.count += 1

    def close(self) -> None:
        if self.container is not None:
            if self.count:
                for packet in self.stream.encode():
                    self.container.mux(packet)
            self.container.close()
            self.container = None

    def __enter__(self) -> VideoEncoder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def codec_name(path: str | os.PathLike) -> str:
    """The codec of a video file's stream as LeRobot records it (``h264``, ``av1``), which is
    not the encoder's name (``libx264``, ``libsvtav1``)."""
    av = require_av()
    with av.open(os.fspath(path)) as container:
        return container.streams.video[0].codec.canonical_name


def decode_frames(path: str | os.PathLike) -> np.ndarray:
    """Every frame of a video file as ``[N, H, W, 3]`` uint8 RGB, in presentation order."""
    av = require_av()
    if not os.path.exists(path):
        raise FileNotFoundError(f"no video file at {os.fspath(path)!r}")
    with av.open(os.fspath(path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    if not frames:
        raise ValueError(f"{os.fspath(path)!r} holds no video frame")
    return np.stack(frames)
