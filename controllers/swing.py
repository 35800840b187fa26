"""Swing-foot trajectories: lift, travel and touch down smoothly, at zero velocity and acceleration."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .footsteps import Footstep
from .rotations import wrap_angle


def quintic(u: float) -> tuple[float, float, float]:
    """s(u) = 10u^3 - 15u^4 + 6u^5 on [0, 1] and its first two derivatives (zero at both ends)."""
    u = min(max(u, 0.0), 1.0)
    return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4, 60 * u - 180 * u**2 + 120 * u**3)


def bump(u: float) -> tuple[float, float, float]:
    """b(u) = 64 u^3 (1-u)^3: 1 at mid-swing; value, slope and curvature zero at both ends."""
    u = min(max(u, 0.0), 1.0)
    w = u * (1 - u)
    dw = 1 - 2 * u
    return 64 * w**3, 192 * w**2 * dw, 192 * (2 * w * dw * dw - 2 * w * w)


class SwingTrajectory:
    """From a lift-off footstep to a landing footstep over `duration`, apex `lift` above the line."""

    def __init__(self, start: Footstep, start_z: float, end: Footstep, end_z: float, duration: float, lift: float):
        self.start, self.end = start, end
        self.z0, self.z1 = start_z, end_z
        self.T, self.lift = duration, lift
        self.dyaw = wrap_angle(end.yaw - start.yaw)

    def evaluate(self, t: float) -> tuple[pin.SE3, np.ndarray, np.ndarray]:
        """Pose X_WF, twist [v; w] and classical acceleration [a; alpha] (world aligned) at time t."""
        u = t / self.T
        s, ds, dds = quintic(u)
        b, db, ddb = bump(u)
        ds, dds, db, ddb = ds / self.T, dds / self.T**2, db / self.T, ddb / self.T**2
        d_xy = self.end.xy - self.start.xy
        dz = self.z1 - self.z0
        p = np.array([*(self.start.xy + s * d_xy), self.z0 + s * dz + self.lift * b])
        v = np.array([*(ds * d_xy), ds * dz + self.lift * db])
        a = np.array([*(dds * d_xy), dds * dz + self.lift * ddb])
        yaw = self.start.yaw + s * self.dyaw
        X = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), p)
        twist = np.concatenate([v, [0.0, 0.0, ds * self.dyaw]])
        acc = np.concatenate([a, [0.0, 0.0, dds * self.dyaw]])
        return X, twist, acc
