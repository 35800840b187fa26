"""Arm inverse kinematics: joint targets that put a gripper's grasp point at a pose.

Damped least squares on one arm's joints, every other joint held at the given configuration
(the measured base and legs, the commanded waist). Used to turn a hand goal into the arm joint
channels of the whole-body command, the way a teleoperation retargeter does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .model import RobotModel

LIMIT_MARGIN = 0.08   # rad kept from each joint limit: the QP needs room to brake a joint there


@dataclass
class IkResult:
    q_arm: np.ndarray          # the arm's joint angles, in the spec's arm channel order
    position_error: float      # m
    angle_error: float         # rad
    converged: bool


# The fingers point along -z of the gripper frame and close along its y axis.

def front_grasp_rotation(yaw: float, pitch_down: float = 0.0) -> np.ndarray:
    """R_WG for fingers pointing forward along `yaw` (tilted down by pitch), closing sideways."""
    point = np.array([np.cos(yaw) * np.cos(pitch_down), np.sin(yaw) * np.cos(pitch_down), -np.sin(pitch_down)])
    y = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    z = -point
    return np.column_stack([np.cross(y, z), y, z])


class ArmIK:
    """Per-arm IK on a private copy of the robot's Pinocchio data."""

    def __init__(self, robot: RobotModel, arm_joints: dict[str, list[str]]):
        self.robot = robot
        self.model = robot.model
        self.data = self.model.createData()
        self.arms = {}
        for side, names in arm_joints.items():
            gripper = robot.spec.grippers[side]
            frame = self.model.getFrameId(gripper.frame)
            idx_q = np.array([self.model.idx_qs[self.model.getJointId(n)] for n in names])
            idx_v = np.array([self.model.idx_vs[self.model.getJointId(n)] for n in names])
            lo = self.model.lowerPositionLimit[idx_q] + LIMIT_MARGIN
            hi = self.model.upperPositionLimit[idx_q] - LIMIT_MARGIN
            self.arms[side] = (frame, np.array(gripper.grasp_point), idx_q, idx_v, lo, hi)

    def q_index(self, side: str) -> np.ndarray:
        """Where the arm's joints sit in the Pinocchio configuration."""
        return self.arms[side][2]

    def grasp_pose(self, q: np.ndarray, side: str) -> pin.SE3:
        """World pose of the grasp point (with the gripper frame's orientation) at q."""
        frame, p_G, *_ = self.arms[side]
        pin.framesForwardKinematics(self.model, self.data, q)
        X_WF = self.data.oMf[frame]
        return pin.SE3(X_WF.rotation, X_WF.translation + X_WF.rotation @ p_G)

    def solve(self, q: np.ndarray, side: str, p_W: np.ndarray, R_W: np.ndarray | None = None, *,
              point_W: np.ndarray | None = None, seeds: tuple[np.ndarray, ...] = (),
              orientation_weight: float = 0.5, iterations: int = 60, damping: float = 1e-3,
              tol_position: float = 0.005, tol_angle: float = 0.05) -> IkResult:
        """Arm joints putting the grasp point at p_W with rotation R_W, or with the fingers
        pointing along `point_W` (rotation about that axis left free). Tries the current arm
        configuration and each seed, position first then orientation; returns the best."""
        idx_q = self.arms[side][2]
        best = None
        for seed in (q[idx_q],) + tuple(seeds):
            q0 = q.copy()
            q0[idx_q] = np.clip(seed, self.arms[side][4], self.arms[side][5])
            for w in (0.05, orientation_weight):
                result, q0 = self._dls(q0, side, np.asarray(p_W, float), R_W, point_W, w, iterations, damping,
                                       tol_position, tol_angle)
            cost = result.position_error + 0.2 * result.angle_error
            if best is None or cost < best[0]:
                best = (cost, result)
            if result.converged:
                break
        return best[1]

    def _dls(self, q, side, p_W, R_W, point_W, w_rot, iterations, damping, tol_p, tol_a):
        frame, p_G, idx_q, idx_v, lo, hi = self.arms[side]
        q = q.copy()
        W = np.diag([1.0, 1.0, 1.0] + [w_rot] * 3)
        err_p = err_a = np.inf
        for _ in range(iterations):
            X = self.grasp_pose(q, side)
            err_p_vec = p_W - X.translation
            if R_W is not None:
                err_r_vec = pin.log3(R_W @ X.rotation.T)          # world-aligned rotation error
            else:
                pointing = -X.rotation[:, 2]                       # the fingers point along -z
                err_r_vec = np.cross(pointing, point_W / np.linalg.norm(point_W))
            err_p, err_a = float(np.linalg.norm(err_p_vec)), float(np.linalg.norm(err_r_vec))
            if err_p < tol_p and err_a < tol_a:
                break
            pin.computeJointJacobians(self.model, self.data, q)
            J = pin.getFrameJacobian(self.model, self.data, frame, pin.LOCAL_WORLD_ALIGNED)[:, idx_v]
            J[:3] -= _skew(X.rotation @ p_G) @ J[3:]          # point velocity: v + w x offset
            JW = W @ J
            rhs = JW.T @ (W @ np.concatenate([err_p_vec, err_r_vec]))
            dq = np.linalg.solve(JW.T @ JW + damping * np.eye(len(idx_v)), rhs)
            q[idx_q] = np.clip(q[idx_q] + np.clip(dq, -0.3, 0.3), lo, hi)
        ok = err_p < 2 * tol_p and err_a < 2 * tol_a
        return IkResult(q[idx_q].copy(), err_p, err_a, ok), q


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
