"""Pose conventions and conversions shared by every layer.

Quaternions are (w, x, y, z), scalar first, as in MuJoCo and pytorch-kinematics, and are
canonicalised to w >= 0 where the library produces them. Rotation matrices hold the frame's axes
as columns.
"""

from __future__ import annotations

import mujoco
import numpy as np

QUATERNION_NORM_EPS = 1e-6


def as_finite_vector(value, size: int, name: str, layout: str = "") -> np.ndarray:
    """A finite float64 vector of ``size``, or a ``ValueError`` naming ``name`` and the value."""
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},){layout}, got {v.shape}")
    if not np.isfinite(v).all():  # the method: np.all's dispatch costs more than the test
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


def as_position(value, name: str = "position") -> np.ndarray:
    """A finite 3-vector, or a ``ValueError`` that names ``name`` and the bad value."""
    return as_finite_vector(value, 3, name)


def as_unit_quaternion(value, name: str = "quaternion") -> np.ndarray:
    """A (w, x, y, z) quaternion normalised to unit length; zero or non-finite raises."""
    q = as_finite_vector(value, 4, name, " as (w, x, y, z)")
    largest = float(np.max(np.abs(q)))
    scaled = q / largest if largest > 0 else q  # the norm of 1e308s would overflow to inf
    norm = largest * float(np.linalg.norm(scaled))
    if not norm >= QUATERNION_NORM_EPS:
        raise ValueError(f"{name} has norm {norm:.3g}; a rotation needs a non-zero quaternion")
    return scaled / np.linalg.norm(scaled)


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit (w, x, y, z) quaternion."""
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(quaternion, dtype=np.float64))
    return out.reshape(3, 3)


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit (w, x, y, z) quaternion with w >= 0 of a 3x3 rotation matrix."""
    out = np.empty(4)
    mujoco.mju_mat2Quat(out, np.ascontiguousarray(rotation, dtype=np.float64).reshape(9))
    return -out if out[0] < 0 else out


def pose_matrix(position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position and a unit quaternion."""
    transform = np.eye(4)
    transform[:3, :3] = quaternion_to_matrix(quaternion)
    transform[:3, 3] = position
    return transform


def rotation_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between ``[..., 3, 3]`` matrices ``a`` and ``b``.

    Uses atan2(|skew|, cos) rather than arccos of the trace, which loses precision near zero.
    """
    r = np.swapaxes(a, -1, -2) @ b
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1) / 2
    skew = np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    return np.arctan2(np.linalg.norm(skew, axis=-1) / 2, cos)


def look_at_quaternion(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Orientation (w, x, y, z) of a MuJoCo camera at ``eye`` looking at ``target``.

    MuJoCo cameras look along their -z axis with +y up in the image.
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight along ``up``: pick any right
        right = np.cross(forward, [1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    return matrix_to_quaternion(np.stack([right, true_up, -forward], axis=1))


def frame_from_axes(approach, fingers, approach_axis: int = 2, finger_axis: int = 1) -> np.ndarray:
    """Rotation whose ``approach_axis`` column is ``approach`` and ``finger_axis`` column is
    ``fingers`` (made orthogonal to it); the third completes a right-handed frame.

    Defaults: the Panda hand (z out of the fingers, y along their travel); the ViperX gripper
    approaches along x (``approach_axis=0``). Robots record theirs as ``BimanualRobot.tcp_axes``.
    """
    if approach_axis == finger_axis or {approach_axis, finger_axis} - {0, 1, 2}:
        raise ValueError(
            f"axes must be two different of 0, 1, 2, got {approach_axis}, {finger_axis}"
        )
    a = np.asarray(approach, dtype=np.float64)
    a = a / np.linalg.norm(a)
    f = np.asarray(fingers, dtype=np.float64)
    f = f - np.dot(f, a) * a
    f /= np.linalg.norm(f)
    columns = [None, None, None]
    columns[approach_axis], columns[finger_axis] = a, f
    k = 3 - approach_axis - finger_axis
    columns[k] = np.cross(columns[(k + 1) % 3], columns[(k + 2) % 3])
    return np.stack(columns, axis=1)
