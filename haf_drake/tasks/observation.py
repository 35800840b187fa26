"""`observation.state`: the robot's proprioception, defined once for datasets and policies.

Measured actuated joint positions (spec joint order), then the pelvis height, roll and pitch,
and the pelvis velocity in the heading frame (forward, lateral, yaw rate). Nothing that needs
a world map: the absolute x, y and heading are not observed.
"""

from __future__ import annotations

import numpy as np

from controllers.model import RobotModel
from controllers.rotations import R_from_quat_xyzw, yaw_of

BASE_NAMES = ("pelvis_z", "pelvis_roll", "pelvis_pitch", "base_vx", "base_vy", "base_yaw_rate")


def proprio_names(robot: RobotModel) -> list[str]:
    return [j.name for j in robot.joints] + list(BASE_NAMES)


def proprioception(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Pinocchio free-flyer (q, v) -> observation.state (float32)."""
    R_WB = R_from_quat_xyzw(*q[3:7])
    roll = np.arctan2(R_WB[2, 1], R_WB[2, 2])
    pitch = -np.arcsin(np.clip(R_WB[2, 0], -1.0, 1.0))
    yaw = np.arctan2(R_WB[1, 0], R_WB[0, 0])
    v_W = R_WB @ v[0:3]                     # Pinocchio's base velocity is in the base frame
    w_W = R_WB @ v[3:6]
    c, s = np.cos(yaw), np.sin(yaw)
    v_H = np.array([c * v_W[0] + s * v_W[1], -s * v_W[0] + c * v_W[1]])
    base = np.array([q[2], roll, pitch, v_H[0], v_H[1], w_W[2]])
    return np.concatenate([q[7:], base]).astype(np.float32)


def base_yaw(q: np.ndarray) -> float:
    return yaw_of(R_from_quat_xyzw(*q[3:7]))
