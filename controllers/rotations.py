"""Rotation helpers, one home: quaternions to matrices, the yaw of a rotation, planar rotations,
angle wrapping and a body's heading frame (thin wrappers over Pinocchio where it has them)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin


def R_from_quat_wxyz(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), normalised first (Drake's order)."""
    return pin.Quaternion(float(w), float(x), float(y), float(z)).normalized().toRotationMatrix()


def R_from_quat_xyzw(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first (Pinocchio's q order)."""
    return R_from_quat_wxyz(w, x, y, z)


def yaw_of(R: np.ndarray) -> float:
    """Heading of a rotation: the angle of its x axis in the horizontal plane."""
    return math.atan2(R[1][0], R[0][0])


def yaw_of_quat_wxyz(w, x, y, z):
    """Heading of unit quaternions (w, x, y, z), elementwise on arrays: `yaw_of` without the matrix."""
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_angle(a: float) -> float:
    """`a` in [-pi, pi)."""
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def mean_angle(a: float, b: float) -> float:
    """The angle halfway between `a` and `b` on the circle."""
    return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


def rot2(yaw: float) -> np.ndarray:
    """2D rotation by `yaw`."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def rot_z(yaw: float) -> np.ndarray:
    """3D rotation by `yaw` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def in_heading_frame(p_W: np.ndarray, R_WB: np.ndarray, p_WB: np.ndarray) -> np.ndarray:
    """World point(s) p_W (..., 3) in body B's heading frame: origin at B, x along B's heading,
    z up (B's roll and pitch ignored)."""
    return (np.asarray(p_W, float) - np.asarray(p_WB, float)) @ rot_z(yaw_of(R_WB))
