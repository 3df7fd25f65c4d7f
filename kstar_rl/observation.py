"""`PolicyObservation`: the one description of what a policy observes.

A policy's config (`KStarConfig.observation`) derives it; collection (which cameras to render
and record, at what size, with which modalities), the replay buffer (which keys a training
window carries), the env factory and evaluation (which cameras the envs render) all read it, so
an image policy trained from a store is evaluated on envs that render exactly what it was
trained on. `check_store` fails before any training step when a store lacks something the
policy needs, naming the key and both values.

Keys are the env's observation keys (under ``"observation"`` in a TensorDict): low-dimensional
``joint_pos``, ``gripper``, ``tcp_pose``, ``object_state``; images ``(modality, camera)`` for
modality ``rgb`` (uint8 ``[H, W, 3]``), ``depth`` (m, ``[H, W]``), ``points`` (world frame,
``[H, W, 3]``); the instruction's feature ``text_features`` (`InstructionFeatures`).
"""

from __future__ import annotations

from dataclasses import dataclass

from kstar_rl.envs.cameras import CameraConfig, recorded_zoom, zoom_pairs
from kstar_rl.keys import (
    DEPTH,
    IMAGE_MODALITIES,
    JOINT_POS,
    LOW_DIM_KEYS,
    OBSERVATION,
    POINTS,
    RGB,
    TEXT_FEATURES,
)

IMAGE_FRAME_RANKS = {RGB: 3, DEPTH: 2, POINTS: 3}


class ObservationMismatchError(ValueError):
    """A store, env or batch does not hold what the policy observes."""


@dataclass(frozen=True)
class PolicyObservation:
    """What a policy reads at every keyframe.

    Attributes:
        state: low-dimensional keys fed to the state encoder (``object_state`` only when the
            policy is given object poses).
        joints: whether the joint angles are read (robot graph, kinematic module), in or
            outside the state encoder.
        cameras: camera names rendered for the vision encoder (empty: no images).
        image_size: square image size in pixels.
        rgb, depth, points: the image modalities read.
        zoom: ``(camera, factor)`` pairs: those cameras' centre crops (`CameraConfig.zoom`).
        instruction: whether the task instruction's feature is read (language on).
    """

    state: tuple[str, ...]
    joints: bool = True
    cameras: tuple[str, ...] = ()
    image_size: int = 0
    rgb: bool = True
    depth: bool = False
    points: bool = False
    zoom: tuple[tuple[str, float], ...] = ()
    instruction: bool = False

    def __post_init__(self):
        object.__setattr__(self, "zoom", zoom_pairs(self.zoom))
        unknown = [k for k in self.state if k not in LOW_DIM_KEYS]
        if unknown:
            raise ValueError(f"unknown state key(s) {unknown}; expected a subset of {LOW_DIM_KEYS}")
        if self.cameras and self.image_size < 1:
            raise ValueError(f"cameras {self.cameras} need image_size >= 1, got {self.image_size}")
        # validates camera names and modalities
        self.camera_config()

    @property
    def low_dim_keys(self) -> tuple[str, ...]:
        """Every low-dimensional key read (the state's, plus the joints when used)."""
        extra = (JOINT_POS,) if self.joints and JOINT_POS not in self.state else ()
        return (*self.state, *extra)

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(m for m in IMAGE_MODALITIES if getattr(self, m)) if self.cameras else ()

    @property
    def image_keys(self) -> tuple[tuple[str, str], ...]:
        """``(modality, camera)`` for every image read."""
        return tuple((m, c) for m in self.modalities for c in self.cameras)

    def nested_keys(self, instruction: bool = True) -> list[tuple[str, ...]]:
        """The ``("observation", ...)`` keys read: low-dim, then images, then (with
        ``instruction`` and language on) the instruction's feature, which has no history."""
        keys = [(OBSERVATION, k) for k in self.low_dim_keys]
        keys += [(OBSERVATION, *k) for k in self.image_keys]
        if instruction and self.instruction:
            keys.append((OBSERVATION, TEXT_FEATURES))
        return keys

    def camera_config(self) -> CameraConfig:
        """What the env renders for this policy (nothing without cameras)."""
        if not self.cameras:
            return CameraConfig()
        return CameraConfig(
            self.cameras,
            self.image_size,
            self.image_size,
            self.rgb,
            self.depth,
            self.points,
            self.zoom,
        )

    def image_frame_shape(self, modality: str) -> tuple[int, ...]:
        size = self.image_size
        return (size, size, 3) if IMAGE_FRAME_RANKS[modality] == 3 else (size, size)

    def check_store(self, storage) -> None:
        """Raise `ObservationMismatchError` naming the key when ``storage`` (a `ZarrStorage`)
        lacks a key this policy reads, holds an image at another size, or has no instruction
        while language is on."""
        name = getattr(storage, "store_path", "the store")
        keys = set(storage.keys)
        for key in self.low_dim_keys:
            if key not in keys:
                raise ObservationMismatchError(
                    f"the policy observes ('observation', {key!r}); {name} has no {key!r} "
                    f"(it has {sorted(map(str, keys))})"
                )
        for modality, camera in self.image_keys:
            expected = self.image_frame_shape(modality)
            if (modality, camera) not in keys:
                recorded = sorted(
                    c for m, c in (k for k in keys if isinstance(k, tuple)) if m == modality
                )
                raise ObservationMismatchError(
                    f"the policy observes ('observation', {modality!r}, {camera!r}) at "
                    f"{list(expected)}; {name} has no {modality!r} for {camera!r} "
                    f"(its {modality!r} cameras: {recorded or 'none'}); collect with "
                    f"the policy's cameras and modalities"
                )
            found = tuple(storage.frame_shape((modality, camera)))
            if found != expected:
                raise ObservationMismatchError(
                    f"the policy observes ('observation', {modality!r}, {camera!r}) at "
                    f"{list(expected)}; {name} holds it at {list(found)}"
                )
        store_zoom = recorded_zoom(storage.attributes)
        if self.cameras and store_zoom != self.zoom:
            raise ObservationMismatchError(
                f"the policy observes its cameras with zoom {dict(self.zoom) or 'none'}; {name} "
                f"was recorded with zoom {dict(store_zoom) or 'none'}"
            )
        if self.instruction and not storage.attributes.get("instruction"):
            raise ObservationMismatchError(
                f"language is on but {name} has no 'instruction' attribute"
            )
