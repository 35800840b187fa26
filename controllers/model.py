"""The humanoid in Pinocchio (free flyer): frames, nominal posture, dynamics terms for the QP."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .robot_spec import RobotSpec

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class JointInfo:
    """An actuated 1-DoF joint: its name and its indices in Pinocchio's q and v."""

    name: str
    idx_q: int
    idx_v: int


class RobotModel:
    """Pinocchio model of a floating-base humanoid described by a RobotSpec.

    Pinocchio conventions: q = [x y z, qx qy qz qw, joints], v = [v_B, w_B, joints] with the
    base twist expressed in the base frame. Drake's differ; see haf_drake.sim.joint_map.
    """

    def __init__(self, urdf_path: str, spec: RobotSpec):
        self.spec = spec
        self.model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        m = self.model
        self.nq, self.nv = m.nq, m.nv
        self.na = m.nv - 6
        self.joints = [JointInfo(m.names[j], m.idx_qs[j], m.idx_vs[j]) for j in range(2, m.njoints)]
        self.joint_index = {j.name: k for k, j in enumerate(self.joints)}  # name -> actuated index
        self.mass = float(pin.computeTotalMass(m))
        self.frame = {name: m.getFrameId(name) for name in self._frame_names(spec)}
        self.torque_limit = spec.torque_limit_scale * m.effortLimit[6:].copy()
        self.q_min = m.lowerPositionLimit[7:].copy()
        self.q_max = m.upperPositionLimit[7:].copy()
        self.v_max = m.velocityLimit[6:].copy()
        self.damping = m.damping[6:].copy()
        self.q_nominal = self.nominal_configuration()
        self._zero_v = np.zeros(self.nv)

    def _frame_names(self, spec: RobotSpec) -> list[str]:
        names = [spec.base_body, spec.torso_body, spec.head_body, spec.camera.frame]
        names += [f.sole_frame for f in spec.feet.values()] + list(spec.hands.values())
        names += [g.frame for g in spec.grippers.values() if g.frame]
        for name in names:
            if not self.model.existFrame(name):
                raise ValueError(f"robot spec {spec.name!r} names frame {name!r}, not in the URDF")
        return names

    def nominal_configuration(self) -> np.ndarray:
        """Nominal posture with the base placed so that both soles rest flat on z = 0."""
        q = pin.neutral(self.model)
        for name, value in self.spec.nominal_posture.items():
            if name not in self.joint_index:
                raise ValueError(f"nominal_posture names joint {name!r}, not an actuated joint")
            q[self.joints[self.joint_index[name]].idx_q] = value
        pin.framesForwardKinematics(self.model, self.data, q)
        soles = [self.data.oMf[self.frame[f.sole_frame]].translation for f in self.spec.feet.values()]
        q[0] -= np.mean([s[0] for s in soles])
        q[1] -= np.mean([s[1] for s in soles])
        q[2] -= np.mean([s[2] for s in soles])
        return q

    def actuated_q(self, q: np.ndarray) -> np.ndarray:
        return q[7:]

    def update(self, q: np.ndarray, v: np.ndarray) -> None:
        """All dynamics terms the QP needs at (q, v): data.M, self.h, Jacobians, drifts, CoM."""
        m, d = self.model, self.data
        pin.crba(m, d, q, pin.Convention.WORLD)       # M, both triangles
        self.h = pin.rnea(m, d, q, v, self._zero_v)   # h, and data.a at zero ddq: the frame drifts
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacements(m, d)
        pin.jacobianCenterOfMass(m, d, q, False)
        pin.centerOfMass(m, d, q, v, self._zero_v, False)

    def frame_pose(self, name: str) -> pin.SE3:
        return self.data.oMf[self.frame[name]]

    def frame_jacobian(self, name: str) -> np.ndarray:
        """6 x nv Jacobian [linear; angular] in the LOCAL_WORLD_ALIGNED frame."""
        return pin.getFrameJacobian(self.model, self.data, self.frame[name], LWA)

    def frame_velocity(self, name: str) -> np.ndarray:
        return pin.getFrameVelocity(self.model, self.data, self.frame[name], LWA).vector

    def frame_drift(self, name: str) -> np.ndarray:
        """Classical acceleration of the frame at zero joint acceleration (6, LWA)."""
        return pin.getFrameClassicalAcceleration(self.model, self.data, self.frame[name], LWA).vector

    def point_jacobian(self, name: str, p_F: np.ndarray) -> np.ndarray:
        """3 x nv Jacobian of a point fixed in frame `name` (position p_F in that frame), world aligned."""
        J = self.frame_jacobian(name)
        R = self.data.oMf[self.frame[name]].rotation
        r = R @ p_F
        return J[:3] - pin.skew(r) @ J[3:]

    def com(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CoM position, velocity and drift acceleration (needs update())."""
        return self.data.com[0].copy(), self.data.vcom[0].copy(), self.data.acom[0].copy()
