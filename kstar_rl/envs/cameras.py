"""Offscreen RGB, depth and world-frame point clouds for a subset of the scene's cameras.

One `mujoco.Renderer` serves every camera; nothing is created or rendered when no camera is
asked for. Depth is metric (m along the camera axis); points are in the world frame.

A camera can be zoomed (`CameraConfig.zoom`): it renders with its field of view narrowed so
that the image is the centre crop, 1/zoom of the width and height, of the camera's own image
at zoom times the resolution (a pinhole camera's crop, rendered directly at the final size; the
model's field of view is restored after each render, and the physics never reads it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import mujoco
import numpy as np

from kstar_rl.envs.scene import CAMERAS
from kstar_rl.keys import DEPTH, IMAGE_MODALITIES, POINTS, RGB


def zoom_pairs(zoom) -> tuple[tuple[str, float], ...]:
    """``{camera: factor}`` or ``[(camera, factor), ...]`` as sorted pairs; factors >= 1."""
    items = zoom.items() if isinstance(zoom, Mapping) else zoom
    pairs = tuple(sorted((str(name), float(factor)) for name, factor in items))
    bad = [(name, factor) for name, factor in pairs if not factor >= 1.0]
    if bad:
        raise ValueError(f"zoom factors must be >= 1 (1: the whole field), got {bad}")
    if len({name for name, _ in pairs}) != len(pairs):
        raise ValueError(f"zoom names a camera twice: {pairs}")
    return pairs


def recorded_zoom(attributes) -> tuple[tuple[str, float], ...]:
    """The zoom a store's attributes say its cameras were recorded with (none: ``()``)."""
    return zoom_pairs(attributes.get("camera_zoom") or {})


def zoomed_fovy(fovy: float, zoom: float) -> float:
    """The vertical field of view (degrees) whose image is the centre 1/zoom of ``fovy``'s."""
    return float(np.rad2deg(2 * np.arctan(np.tan(np.deg2rad(fovy) / 2) / zoom)))


@dataclass(frozen=True)
class CameraConfig:
    """Which cameras and what of them to render.

    Attributes:
        names: any subset of the six scene cameras.
        height, width: image size in pixels.
        rgb, depth, points: which modalities to return (points need depth).
        zoom: ``(camera, factor)`` pairs, factor >= 1: that camera's centre crop of 1/factor
            of its field (a dict is accepted and stored as sorted pairs).
    """

    names: tuple[str, ...] = ()
    height: int = 128
    width: int = 128
    rgb: bool = True
    depth: bool = False
    points: bool = False
    zoom: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "zoom", zoom_pairs(self.zoom))
        unzoomable = [name for name, _ in self.zoom if name not in self.names]
        if unzoomable:
            raise ValueError(f"zoom names camera(s) {unzoomable} not among {self.names}")
        unknown = [n for n in self.names if n not in CAMERAS]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; expected a subset of {CAMERAS}")
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"camera names repeat: {self.names}")
        if self.height < 1 or self.width < 1:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        if self.names and not (self.rgb or self.depth or self.points):
            raise ValueError("cameras are requested but no modality (rgb, depth, points) is on")

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(m for m in IMAGE_MODALITIES if getattr(self, m))


class CameraRig:
    """Renders the configured cameras of a compiled scene."""

    def __init__(
        self,
        model: mujoco.MjModel,
        config: CameraConfig,
        model_cameras: Mapping[str, str] | None = None,
    ):
        """``model_cameras`` maps a camera name of the config to the model's own camera of
        that role, for models built elsewhere (gym-aloha's ``top`` is the ``overhead``)."""
        self.config = config
        self.model = model
        self._renderer = None
        aliases = model_cameras or {}
        self._ids = {name: model.camera(aliases.get(name, name)).id for name in config.names}
        zoom = dict(config.zoom)  # the field of view each camera renders with
        self._fovy = {
            name: zoomed_fovy(float(model.cam_fovy[self._ids[name]]), zoom.get(name, 1.0))
            for name in config.names
        }
        if config.names:
            self._renderer = mujoco.Renderer(model, height=config.height, width=config.width)
            self._rays = {name: self._camera_rays(name) for name in config.names}

    def _camera_rays(self, name: str) -> np.ndarray:
        """Per pixel, the camera-frame direction scaled so that its -z component is 1."""
        h, w = self.config.height, self.config.width
        fovy = np.deg2rad(self._fovy[name])
        focal = (h / 2) / np.tan(fovy / 2)
        u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        x = (u - w / 2) / focal
        y = -(v - h / 2) / focal
        return np.stack([x, y, -np.ones_like(x)], axis=-1)

    def image_coordinates(self, data: mujoco.MjData, name: str, points) -> np.ndarray:
        """[..., 2] where world ``points`` [..., 3] land in camera ``name``'s image as this rig
        renders it (its zoom included): (x right, y down), -1 to 1 across the image, beyond
        it outside. The inverse of the rays behind ``points``; for choosing a zoom that keeps
        an object in view (bench/zoom_fit.py)."""
        if name not in self._ids:
            raise ValueError(f"camera {name!r} is not rendered by this rig: {self.config.names}")
        cam = self._ids[name]
        rotation = data.cam_xmat[cam].reshape(3, 3)
        local = (np.asarray(points, dtype=np.float64) - data.cam_xpos[cam]) @ rotation
        depth = -local[..., 2:3]
        if np.any(depth <= 0):
            raise ValueError(f"points behind camera {name!r} have no image position")
        half_height = np.tan(np.deg2rad(self._fovy[name]) / 2)
        aspect = self.config.height / self.config.width
        scale = np.array([aspect, -1.0]) / half_height
        return local[..., :2] / depth * scale

    def render(self, data: mujoco.MjData) -> dict[str, dict[str, np.ndarray]]:
        """``{modality: {camera: array}}``: rgb uint8 [H, W, 3], depth float32 [H, W],
        points float32 [H, W, 3] (world frame)."""
        if self._renderer is None:
            return {}
        out: dict[str, dict[str, np.ndarray]] = {m: {} for m in self.config.modalities}
        renderer = self._renderer
        for name in self.config.names:
            cam = self._ids[name]
            own = float(self.model.cam_fovy[cam])
            self.model.cam_fovy[cam] = self._fovy[name]
            try:
                renderer.update_scene(data, camera=cam)
            finally:
                self.model.cam_fovy[cam] = own
            if self.config.rgb:
                out[RGB][name] = renderer.render().copy()
            if self.config.depth or self.config.points:
                renderer.enable_depth_rendering()
                depth = renderer.render().astype(np.float32)
                renderer.disable_depth_rendering()
                if self.config.depth:
                    out[DEPTH][name] = depth
                if self.config.points:
                    rotation = data.cam_xmat[cam].reshape(3, 3)
                    local = self._rays[name] * depth[..., None]
                    out[POINTS][name] = (local @ rotation.T + data.cam_xpos[cam]).astype(np.float32)
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
