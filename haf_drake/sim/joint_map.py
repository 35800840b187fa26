"""The one place where Drake and Pinocchio state layouts meet, mapped by joint name.

Drake (floating body):  q = [qw qx qy qz, x y z, joints...],  v = [w_W, v_W, joints...]
                        (base twist in the world frame, joints in Drake's own order).
Pinocchio (free flyer): q = [x y z, qx qy qz qw, joints...],  v = [v_B, w_B, joints...]
                        (base twist in the base frame, joints in URDF tree order).
Actuation: Drake's actuator order <-> Pinocchio's actuated-joint order.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from controllers.model import RobotModel
from controllers.rotations import R_from_quat_wxyz


class StateMap:
    """Index maps between a Drake plant's state/actuation and a Pinocchio RobotModel."""

    def __init__(self, plant: MultibodyPlant, robot: RobotModel, instance: ModelInstanceIndex):
        self.plant, self.robot, self.instance = plant, robot, instance
        # Indices are local to the robot instance's state (other instances, e.g. task objects,
        # may share the plant): global coordinate -> position within the instance's vector.
        nq, nv = plant.num_positions(), plant.num_velocities()
        local_q = {int(g): i for i, g in enumerate(plant.GetPositionsFromArray(instance, np.arange(nq, dtype=float)))}
        local_v = {int(g): i for i, g in enumerate(plant.GetVelocitiesFromArray(instance, np.arange(nv, dtype=float)))}
        base = plant.GetBodyByName(robot.spec.base_body, instance)
        if not base.is_floating_base_body():
            raise ValueError(f"{robot.spec.base_body} is not a floating body in the Drake plant")
        self.base_q0 = local_q[base.floating_positions_start()]
        self.base_v0 = local_v[base.floating_velocities_start_in_v()]
        self.nq_drake, self.nv_drake = plant.num_positions(instance), plant.num_velocities(instance)
        drake_q, drake_v, pin_q, pin_v = [], [], [], []
        for j in robot.joints:
            joint = plant.GetJointByName(j.name, instance)
            if joint.num_positions() != 1:
                raise ValueError(f"joint {j.name} has {joint.num_positions()} positions in Drake")
            drake_q.append(local_q[joint.position_start()])
            drake_v.append(local_v[joint.velocity_start()])
            pin_q.append(j.idx_q)
            pin_v.append(j.idx_v)
        self.drake_q, self.drake_v = np.array(drake_q), np.array(drake_v)
        self.pin_q, self.pin_v = np.array(pin_q), np.array(pin_v)
        # One gather each for drake_to_pin: Drake's [q; v] -> Pinocchio's q and v.
        b, bv, nq = self.base_q0, self.base_v0, self.nq_drake
        q_idx = np.zeros(self.robot.nq, dtype=int)
        q_idx[0:3] = np.arange(b + 4, b + 7)
        q_idx[3:7] = [b + 1, b + 2, b + 3, b]                 # wxyz -> xyzw
        q_idx[self.pin_q] = self.drake_q
        v_idx = np.zeros(self.robot.nv, dtype=int)
        v_idx[0:6] = nq + np.r_[bv + 3:bv + 6, bv:bv + 3]      # [w_W, v_W] -> [v_W, w_W]
        v_idx[self.pin_v] = nq + self.drake_v
        self._q_gather, self._v_gather = q_idx, v_idx
        # Actuators, in the order of the instance's actuation input port -> Pinocchio actuated index.
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(instance)]
        self.actuator_to_pin = np.array([robot.joint_index[a.joint().name()] for a in actuators], dtype=int)
        missing = set(range(robot.na)) - set(self.actuator_to_pin.tolist())
        if missing:
            names = [robot.joints[i].name for i in sorted(missing)]
            raise ValueError(f"joints without a Drake actuator: {names}")

    def drake_to_pin(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Drake state [q; v] -> Pinocchio (q, v)."""
        q, v = x[self._q_gather], x[self._v_gather]
        qx, qy, qz, qw = q[3:7].tolist()
        q[3:7] /= math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        R_WB = R_from_quat_wxyz(qw, qx, qy, qz)
        v[0:6] = (v[0:6].reshape(2, 3) @ R_WB).reshape(6)        # rows R_WB^T v_W, R_WB^T w_W
        return q, v

    def pin_to_drake(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pinocchio (q, v) -> Drake state [q; v]."""
        qd = np.zeros(self.nq_drake)
        vd = np.zeros(self.nv_drake)
        b, bv = self.base_q0, self.base_v0
        qx, qy, qz, qw = q[3:7]
        qd[b:b + 4] = [qw, qx, qy, qz]
        qd[b + 4:b + 7] = q[0:3]
        R_WB = R_from_quat_wxyz(qw, qx, qy, qz)
        vd[bv:bv + 3] = R_WB @ v[3:6]
        vd[bv + 3:bv + 6] = R_WB @ v[0:3]
        qd[self.drake_q] = q[self.pin_q]
        vd[self.drake_v] = v[self.pin_v]
        return np.concatenate([qd, vd])

    def pin_torque_to_actuation(self, tau: np.ndarray) -> np.ndarray:
        """Actuated torques in Pinocchio joint order -> Drake actuation vector."""
        return tau[self.actuator_to_pin]

    def actuation_to_pin_torque(self, u: np.ndarray) -> np.ndarray:
        tau = np.zeros(self.robot.na)
        tau[self.actuator_to_pin] = u
        return tau
