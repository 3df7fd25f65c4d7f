"""Gymnasium wrappers that make an env's episodes accountable inside TorchRL collectors.

A collector resets its envs itself, without seeds, and dies with the first exception an env
raises. For evaluation each episode must have a known seed, an episode that raises must end as
a recorded failure, and a few episodes should be filmed, all in the worker process that steps
the env. A wrapper's ``info_entries`` name what it adds to ``info``; `make_torchrl_env` reads
them into the collected tensordict.
"""

from __future__ import annotations

import json
import traceback
from collections.abc import Iterable
from pathlib import Path
from typing import ClassVar

import gymnasium as gym
import numpy as np
import torch
from PIL import Image

from kstar_rl.keys import EPISODE_ERROR, EPISODE_SEED, SUCCESS


class SeedSchedule(gym.Wrapper):
    """Each reset takes the next seed of ``seeds``; ``info["episode_seed"]`` reports it
    (-1 once the schedule is spent: those episodes are extra and unseeded)."""

    info_entries: ClassVar[dict[str, torch.dtype]] = {EPISODE_SEED: torch.int64}

    def __init__(self, env: gym.Env, seeds: Iterable[int]):
        super().__init__(env)
        self._seeds = iter(int(s) for s in seeds)
        self._seed = -1

    def reset(self, *, seed=None, options=None):
        self._seed = next(self._seeds, -1)
        obs, info = self.env.reset(seed=self._seed if self._seed >= 0 else None, options=options)
        info[EPISODE_SEED] = np.int64(self._seed)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info[EPISODE_SEED] = np.int64(self._seed)
        return obs, reward, terminated, truncated, info


class EpisodeErrors(gym.Wrapper):
    """An exception in ``step`` ends the episode (terminated, no success) instead of the run.

    ``info["episode_error"]`` flags it; the message and traceback are appended, one JSON line per
    error with the episode's seed, to ``log``.
    """

    info_entries: ClassVar[dict[str, torch.dtype]] = {EPISODE_ERROR: torch.bool}

    def __init__(self, env: gym.Env, log: str | Path):
        super().__init__(env)
        self._log = Path(log)
        self._obs = None
        self._info: dict = {}

    def reset(self, **kwargs):
        self._obs, self._info = self.env.reset(**kwargs)
        self._info[EPISODE_ERROR] = np.bool_(False)
        return self._obs, self._info

    def step(self, action):
        try:
            self._obs, reward, terminated, truncated, self._info = self.env.step(action)
        except Exception as error:  # one bad episode is a failure, not the end of evaluation
            record = {
                "seed": int(self._info.get(EPISODE_SEED, -1)),
                "error": f"{type(error).__name__}: {error}",
                "traceback": traceback.format_exc(limit=4),
            }
            with self._log.open("a") as f:
                f.write(json.dumps(record) + "\n")
            info = {**self._info, SUCCESS: np.bool_(False), EPISODE_ERROR: np.bool_(True)}
            return self._obs, 0.0, True, False, info
        self._info[EPISODE_ERROR] = np.bool_(False)
        return self._obs, reward, terminated, truncated, self._info


class FilmEpisodes(gym.Wrapper):
    """Films the episodes whose seed is in ``seeds``: a frame every ``every`` control steps
    (50 Hz control: ``every=5`` is 10 frames per simulated second, played in real time), so the
    motion between keyframes shows, and the last frame of each keyframe. Each episode is
    written when it ends as ``<out_dir>/<prefix>_seed<seed>.mp4`` (H.264 through
    imageio-ffmpeg), or as a GIF when no ffmpeg is available (needs
    ``render_mode="rgb_array"``). `video_path` says which file a seed got."""

    def __init__(
        self,
        env: gym.Env,
        seeds: Iterable[int],
        out_dir: str | Path,
        prefix: str,
        every: int = 5,
    ):
        super().__init__(env)
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        self._wanted = {int(s) for s in seeds}
        self._out = Path(out_dir)
        self._prefix = prefix
        self._every = every
        self._frames: list[np.ndarray] = []
        self._count = 0
        self._seed = -1
        control_dt = env.unwrapped.controller.config.control_dt
        self.fps = 1.0 / (control_dt * every)
        env.unwrapped.add_control_step_hook(self._on_control_step)

    def _on_control_step(self) -> None:
        if self._frames:
            self._count += 1
            if self._count % self._every == 0:
                self._frames.append(self.env.render())

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._seed = int(info.get(EPISODE_SEED, -1))
        self._frames = [self.env.render()] if self._seed in self._wanted else []
        self._count = 0
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._frames:
            if self._count % self._every:  # the keyframe's end, unless just filmed
                self._frames.append(self.env.render())
            if terminated or truncated:
                self._write()
        return obs, reward, terminated, truncated, info

    def video_path(self, seed: int, extension: str = "mp4") -> Path:
        return self._out / f"{self._prefix}_seed{seed}.{extension}"

    def _write(self) -> None:
        self._out.mkdir(parents=True, exist_ok=True)
        frames = [f for f in self._frames if f is not None]
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (the mp4 writer's ffmpeg)

            imageio.mimsave(self.video_path(self._seed), frames, fps=self.fps, macro_block_size=1)
        except ImportError:  # no ffmpeg here: a GIF of the same frames
            images = [Image.fromarray(f) for f in frames]
            images[0].save(
                self.video_path(self._seed, "gif"),
                save_all=True,
                append_images=images[1:],
                duration=round(1000 / self.fps),
                loop=0,
            )
        self._wanted.discard(self._seed)
        self._frames = []
