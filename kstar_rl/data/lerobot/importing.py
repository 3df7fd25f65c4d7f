"""`import_lerobot`: a LeRobot dataset folder -> a demonstration store.

Two cases. A folder written by `export_lerobot` carries the store's key names, attributes,
seeds and keyframes, and comes back as the same store (numeric arrays exactly; videos
decoded). A foreign dataset (recorded by LeRobot, converted from ALOHA's HDF5 ...) needs a
`LeRobotMapping`; the importer then computes what the store holds beyond joints and grippers:
joint velocities, TCP poses by the library robot's FK, keyframes by the store's rule and, at
each frame, the keyframe action being executed (the TCP pose and gripper command reached at
the next keyframe: "measured" labels, since a foreign dataset has no keyframe commands).

An episode that cannot be read or converted is recorded in the store's ``import`` attribute
with the reason and skipped; the others go on (each is appended atomically).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from kstar_rl.data.keyframes import KeyframeRule, discover_keyframes
from kstar_rl.data.layout import StoreError
from kstar_rl.data.lerobot.folder import EpisodeInfo, LeRobotFolder, LeRobotFormatError
from kstar_rl.data.lerobot.mapping import LeRobotMapping
from kstar_rl.data.lerobot.names import is_video, store_paths
from kstar_rl.data.zarr_storage import ZarrStorage
from kstar_rl.envs.keyframe_env import sign_toward
from kstar_rl.keys import (
    ACTION,
    GRIPPER,
    GRIPPER_COMMAND,
    JOINT_COMMAND,
    JOINT_POS,
    JOINT_VEL,
    RGB,
    TCP_POSE,
    TIME,
)
from kstar_rl.robots import Kinematics, make_robot

LEGACY_SEED, LEGACY_KEYFRAMES_COLUMN = "kstar_rl/episode_seed", "kstar_rl/keyframes"
MANAGED = ("format_version", "keys", "keyframe_rule", "chunks_complete", "statistics")


@dataclass
class ImportReport:
    store: str
    imported: int = 0
    failed: dict[int, str] = field(default_factory=dict)  # dataset episode index -> reason


def import_lerobot(
    root: str | os.PathLike,
    store: str | os.PathLike,
    *,
    mapping: LeRobotMapping | None = None,
    mode: str = "w",
    keyframe_rule: KeyframeRule | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ImportReport:
    """Read the LeRobot dataset at ``root`` into the store at ``store``.

    Args:
        mapping: required for a dataset that `export_lerobot` did not write.
        mode: ``"w"`` replaces a store at ``store``; ``"a"`` appends to it.
        keyframe_rule: the rule for a foreign dataset's keyframes (default `KeyframeRule()`).
        progress: ``progress(done, total)`` after every episode.
    """
    folder = LeRobotFolder(root)
    own = folder.own
    if own is None and mapping is None:
        raise ValueError(
            f"{os.fspath(root)!r} was not written by export_lerobot: pass a LeRobotMapping "
            "saying where its joints, grippers and cameras are (LeRobotMapping.aloha() for "
            "LeRobot's ALOHA datasets)"
        )
    if own is not None and mapping is None:
        attributes = {k: v for k, v in own["attributes"].items() if k not in MANAGED}
        rule = KeyframeRule(**own["attributes"].get("keyframe_rule", {}))
        convert = _exported(folder, own, rule)
    else:
        attributes = _foreign_attributes(folder, mapping, root)
        rule = keyframe_rule or KeyframeRule()
        convert = _foreign(folder, mapping, rule)
    storage = ZarrStorage(store, mode=mode, attributes=attributes, keyframe_rule=rule)
    report = ImportReport(store=os.fspath(store))
    for done, episode in enumerate(folder.episodes, start=1):
        try:
            frames, keyframes, seed = convert(episode)
            storage.append_episode(frames, keyframes=keyframes, seed=seed)
            report.imported += 1
        except (LeRobotFormatError, StoreError, KeyError, IndexError, ValueError) as error:
            report.failed[episode.index] = f"{type(error).__name__}: {error}"
        if progress is not None:
            progress(done, len(folder.episodes))
    previous = dict(storage.attributes.get("import", {}).get("failed_episodes", {}))
    failed = {**previous, **{str(k): v for k, v in report.failed.items()}}
    storage.set_attributes(**{"import": {"source": Path(root).name, "failed_episodes": failed}})
    return report


def _foreign_attributes(folder: LeRobotFolder, mapping: LeRobotMapping, root) -> dict:
    instruction = next(iter(folder.tasks.values()), "")
    if not instruction and folder.episodes and folder.episodes[0].tasks:
        instruction = folder.episodes[0].tasks[0]
    fps = folder.fps
    return {
        "robot": mapping.robot,
        "task": mapping.task,
        "instruction": instruction,
        "control_rate": int(fps) if float(fps).is_integer() else fps,
        "source": {"format": "lerobot", "folder": Path(root).name},
    }


def _exported(folder: LeRobotFolder, own: dict, rule: KeyframeRule):
    """Episodes of a folder `export_lerobot` wrote -> (frames, keyframes, seed). Episodes that
    LeRobot's writer appended later have no recorded seed (-1) and get their keyframes by the
    store's rule, as a recorded episode does."""
    paths = store_paths(own["names"])
    shapes = own.get("shapes", {})
    numeric = [name for name, path in paths.items() if not is_video(path)]
    recorded = own.get("episodes")

    def convert(episode: EpisodeInfo):
        frames = dict(folder.frames(episode, numeric))
        for name, path in paths.items():
            if is_video(path):
                frames[name] = folder.video(episode, name)
        out = {}
        for name, values in frames.items():
            dtype = folder.features[name]["dtype"]
            if dtype != "video":
                values = values.astype(dtype, copy=False)
                if name in shapes:
                    values = values.reshape(len(values), *shapes[name])
            out[paths[name]] = values
        if recorded is None:  # exports before meta/kstar_rl.json kept these as columns
            keyframes = episode.row[LEGACY_KEYFRAMES_COLUMN]
            return out, np.asarray(keyframes, dtype=np.int64), int(episode.row[LEGACY_SEED])
        if episode.index < len(recorded):
            keyframes = np.asarray(recorded[episode.index]["keyframes"], dtype=np.int64)
            return out, keyframes, int(recorded[episode.index]["seed"])
        keyframes = discover_keyframes(out[JOINT_VEL], out[JOINT_POS], out[GRIPPER_COMMAND], rule)
        return out, keyframes, -1

    return convert


def _foreign(folder: LeRobotFolder, mapping: LeRobotMapping, rule: KeyframeRule):
    """Episodes of a foreign dataset -> (frames, keyframes, seed) through ``mapping``."""
    robot = make_robot(mapping.robot)
    kinematics = Kinematics(robot, dtype=torch.float64)
    reference = _home_reference(kinematics, robot)
    arms = len(robot.arm_names)
    columns = {mapping.joint_pos.column, mapping.gripper.column}
    for extra in (mapping.gripper_command, mapping.joint_vel):
        if extra is not None:
            columns.add(extra.column)
    for camera, feature in mapping.images.items():
        if feature not in folder.features:
            raise KeyError(f"{folder.root} has no camera feature {feature!r} for {camera!r}")

    def convert(episode: EpisodeInfo):
        raw = folder.frames(episode, sorted(columns))
        joint_pos = mapping.joint_pos.read(raw)
        if joint_pos.shape[1] != robot.n_joints:
            raise ValueError(
                f"joint_pos picks {joint_pos.shape[1]} values, {mapping.robot} has "
                f"{robot.n_joints} arm joints"
            )
        gripper = mapping.openings(mapping.gripper.read(raw))
        command_source = (
            mapping.openings(mapping.gripper_command.read(raw))
            if mapping.gripper_command is not None
            else gripper
        )
        for name, values in ((GRIPPER, gripper), (GRIPPER_COMMAND, command_source)):
            if values.shape[1] != arms:
                raise ValueError(f"{name} picks {values.shape[1]} values, expected {arms} arms")
        command = (command_source >= 0.5).astype(np.float64)
        if mapping.joint_vel is not None:
            joint_vel = mapping.joint_vel.read(raw)
        else:
            joint_vel = np.gradient(joint_pos, 1.0 / folder.fps, axis=0)
        positions, quaternions = _tcp(kinematics, joint_pos)
        quaternions = _signed(quaternions, reference)
        tcp_pose = np.concatenate([positions, quaternions], axis=-1)  # [T, arms, 7]
        keyframes = discover_keyframes(joint_vel, joint_pos, command, rule)
        frames = {
            TIME: np.arange(len(joint_pos), dtype=np.float64) / folder.fps,
            JOINT_POS: joint_pos.astype(np.float32),
            JOINT_VEL: joint_vel.astype(np.float32),
            GRIPPER: gripper.astype(np.float32),
            GRIPPER_COMMAND: command.astype(np.float32),
            TCP_POSE: tcp_pose.astype(np.float32),
            ACTION: keyframe_actions(tcp_pose, command, keyframes).astype(np.float32),
            # the joints that reach each action's pose: those measured at its keyframe
            JOINT_COMMAND: joint_pos[next_keyframe(keyframes, len(joint_pos))].astype(np.float32),
        }
        for camera, feature in mapping.images.items():
            images = folder.camera(episode, feature)
            frames[f"{RGB}/{camera}"] = _resized(images, mapping.image_size)
        return frames, keyframes, -1

    return convert


def keyframe_actions(
    tcp_pose: np.ndarray, command: np.ndarray, keyframes: np.ndarray
) -> np.ndarray:
    """``[T, 8 * arms]``: at each frame, the keyframe action toward the next keyframe (its TCP
    pose and gripper command, per arm: position, quaternion, gripper), the store's ``action``."""
    target = next_keyframe(keyframes, len(tcp_pose))
    per_arm = np.concatenate([tcp_pose[target], command[target][..., None]], axis=-1)
    return per_arm.reshape(len(tcp_pose), -1)


def next_keyframe(keyframes: np.ndarray, length: int) -> np.ndarray:
    """``[T]``: at each frame, the frame index of the keyframe it moves toward."""
    return keyframes[np.searchsorted(keyframes, np.arange(length), side="left")]


def _tcp(kinematics: Kinematics, joint_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with torch.no_grad():
        out = kinematics(torch.as_tensor(joint_pos, dtype=torch.float64))
    return out.tcp_positions.numpy(), out.tcp_quaternions().numpy()


def _home_reference(kinematics: Kinematics, robot) -> np.ndarray:
    """``[arms, 4]``: the home TCP orientations signed as MuJoCo signs a rotation matrix, the
    reference the envs sign their observed quaternions toward (`BimanualEnv.tcp_poses`)."""
    with torch.no_grad():
        home = kinematics(torch.as_tensor(np.asarray(robot.home), dtype=torch.float64))
    out = np.empty((len(robot.arm_names), 4))
    for arm, rotation in enumerate(home.tcp_rotations.numpy()):
        mujoco.mju_mat2Quat(out[arm], np.ascontiguousarray(rotation).reshape(-1))
    return out


def _signed(quaternions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Each arm's quaternions signed toward its home orientation, as the envs sign theirs."""
    out = np.empty_like(quaternions)
    for arm in range(quaternions.shape[1]):
        out[:, arm] = sign_toward(quaternions[:, arm], reference[arm])
    return out


def _resized(images: np.ndarray, size: int | None) -> np.ndarray:
    if size is None or images.shape[1:3] == (size, size):
        return images
    from PIL import Image

    return np.stack(
        [np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR)) for f in images]
    )
