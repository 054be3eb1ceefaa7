"""Rigid transforms between the camera, gripper and robot base frames."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

__all__ = ["check_transform", "gripper_pose"]


def check_transform(matrix: object, name: str = "transform") -> np.ndarray:
    """Validate a homogeneous rigid transform; return it as float64 ``(4, 4)``.

    Raises :class:`InputError` on a wrong shape, non-finite values, a bottom row other
    than ``[0, 0, 0, 1]`` or a rotation part that is not orthonormal with det +1.
    """
    arr = np.asarray(matrix, dtype=np.float64) if not isinstance(matrix, np.ndarray) else matrix
    try:
        arr = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a 4x4 numeric matrix") from None
    if arr.shape != (4, 4):
        raise InputError(f"{name} must have shape (4, 4), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name} contains NaN or inf")
    if not np.allclose(arr[3], [0, 0, 0, 1], atol=1e-9):
        raise InputError(f"{name} bottom row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    rot = arr[:3, :3]
    with np.errstate(all="ignore"):  # huge entries overflow: not a rotation either way
        orthonormal = np.allclose(rot.T @ rot, np.eye(3), atol=1e-4)
    if not orthonormal or np.linalg.det(rot) < 0:
        raise InputError(f"{name} rotation part is not a proper rotation (orthonormal, det +1)")
    return arr


def gripper_pose(position: np.ndarray, closing: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """4x4 gripper pose with x = closing, z = approach, y = z cross x, at ``position``."""
    x0, x1, x2 = (float(c) for c in closing)
    z0, z1, z2 = (float(a) for a in approach)
    along = x0 * z0 + x1 * z1 + x2 * z2
    x0, x1, x2 = x0 - z0 * along, x1 - z1 * along, x2 - z2 * along
    norm = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / norm, x1 / norm, x2 / norm
    p0, p1, p2 = (float(p) for p in position)
    return np.array(
        [[x0, z1 * x2 - z2 * x1, z0, p0],
         [x1, z2 * x0 - z0 * x2, z1, p1],
         [x2, z0 * x1 - z1 * x0, z2, p2],
         [0.0, 0.0, 0.0, 1.0]]
    )  # fmt: skip
