"""Hand space: each arm's command as its joint targets plus where its gripper goes.

A policy may learn its arm actions with, besides the joint targets, each gripper's pose
relative to the pelvis (the grasp point's position and the first two columns of the gripper's
rotation, the continuous "6D" representation), the waist as commanded. Where the joints alone
ask the model to learn the arm's inverse kinematics from one reach per demonstration, the pose
is nearly where the target is; the joints keep the arm's redundancy (elbow, wrist branch) where
the demonstrations had it.

`to_hand` relabels joint commands (forward kinematics of the commanded waist and arm joints,
the rest of the body nominal; exact). `to_joint` goes back for the controller: the inverse
kinematics of each arm's pose (controllers.arm_ik, the scripted expert's solver), started from
the predicted joints. The command contract to the controller is unchanged.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .arm_ik import ArmIK
from .model import RobotModel

POSE_FIELDS = ("x", "y", "z", "r1", "r2", "r3", "r4", "r5", "r6")   # position, then R[:, 0], R[:, 1]
ROTATION_WEIGHT = 0.3            # m per rad in the inverse kinematics' error (the expert's)
HOLD_BEYOND = 0.05               # m: a pose missed by more keeps the predicted joints
TOLERANCE_M, TOLERANCE_RAD = 0.002, 0.02


def rotation_from_6d(r6: np.ndarray) -> np.ndarray:
    """The rotation whose first two columns are closest to `r6` (Gram-Schmidt)."""
    a, b = np.asarray(r6[:3], float), np.asarray(r6[3:6], float)
    x = a / max(np.linalg.norm(a), 1e-9)
    b = b - x * float(x @ b)
    y = b / max(np.linalg.norm(b), 1e-9)
    return np.column_stack([x, y, np.cross(x, y)])


class HandSpace:
    """Args:
        robot: the controller's Pinocchio model (its spec names the channels, grippers and joints).
    """

    def __init__(self, robot: RobotModel):
        self.robot, spec = robot, robot.spec
        model = robot.model
        self.data = model.createData()
        self.joint_names = [c.name for c in spec.channels]
        channel_q = {i: robot.joints[robot.joint_index[c.joint]] for i, c in enumerate(spec.channels)
                     if c.joint and c.joint in robot.joint_index}
        self.sides = list(spec.grippers)
        self.frame = {s: model.getFrameId(g.frame) for s, g in spec.grippers.items()}
        self.point = {s: np.asarray(g.grasp_point, float) for s, g in spec.grippers.items()}
        gripper_joints = {g.joint for g in spec.grippers.values()}
        self.arm: dict[str, list[int]] = {}      # side -> its arm's channel indices, chain order
        for s in self.sides:
            chain = self._ancestors(model.frames[self.frame[s]].parentJoint)
            self.arm[s] = [i for i, c in enumerate(spec.channels) if c.group == "manip" and i in channel_q
                           and c.joint not in gripper_joints and model.getJointId(c.joint) in chain]
            if not self.arm[s]:
                raise ValueError(f"robot {spec.name!r}: no arm channel moves gripper {s!r}")
        self.posture = [i for i in channel_q if not any(i in a for a in self.arm.values())
                        and spec.channels[i].group != "manip"]      # waist (and neck) joints, as commanded
        self.iq = {i: channel_q[i].idx_q for i in channel_q}
        self.ik = ArmIK(robot, {s: [spec.channels[i].joint for i in self.arm[s]] for s in self.sides})
        self.q0 = robot.q_nominal.copy()
        self.q0[:7] = [0, 0, 0, 0, 0, 0, 1]                # the pelvis at the origin: poses relative to it
        self._layout()

    def _ancestors(self, joint: int) -> set[int]:
        out = set()
        while joint > 0:
            out.add(joint)
            joint = self.robot.model.parents[joint]
        return out

    def _layout(self) -> None:
        """Hand-space channels: every joint-space channel in its place, and each arm's 9 pose
        fields right after its last joint channel."""
        names, self.source = [], []          # source: joint-space channel, or (side, field)
        last = {a[-1]: s for s, a in self.arm.items()}
        for i, name in enumerate(self.joint_names):
            names.append(name)
            self.source.append(i)
            if i in last:
                names += [f"{last[i]}_hand_{f}" for f in POSE_FIELDS]
                self.source += [(last[i], k) for k in range(len(POSE_FIELDS))]
        self.names = names
        self.pose_at = {s: names.index(f"{s}_hand_x") for s in self.sides}
        self.joint_columns = [j for j, src in enumerate(self.source) if isinstance(src, int)]
        self.groups = [self.robot.spec.channels[src].group if isinstance(src, int) else "manip"
                       for src in self.source]

    @property
    def dim(self) -> int:
        return len(self.names)

    def group_slices(self) -> dict[str, tuple[int, int]]:
        """[start, stop) of each command group in the hand-space vector (same groups, same order)."""
        out: dict[str, tuple[int, int]] = {}
        for g0 in self.robot.spec.group_slices():
            idx = [j for j, g in enumerate(self.groups) if g == g0]
            start = idx[0] if idx else (max(b for _, b in out.values()) if out else 0)
            out[g0] = (start, start + len(idx))
        return out

    # -- forward

    def _configuration(self, cmd: np.ndarray) -> np.ndarray:
        q = self.q0.copy()
        for i in self.posture + [i for a in self.arm.values() for i in a]:
            q[self.iq[i]] = cmd[i]
        return q

    def _pose(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        X = self.data.oMf[self.frame[side]]
        return X.act(self.point[side]), X.rotation

    def to_hand(self, commands: np.ndarray) -> np.ndarray:
        """Joint-space commands (T, D) -> hand space (T, dim), float32."""
        commands = np.atleast_2d(np.asarray(commands, float))
        if commands.shape[1] != len(self.joint_names):
            raise ValueError(f"{commands.shape[1]} command channels, robot {self.robot.spec.name!r} has "
                             f"{len(self.joint_names)}")
        out = np.zeros((len(commands), self.dim), np.float32)
        model = self.robot.model
        for t, cmd in enumerate(commands):
            pin.framesForwardKinematics(model, self.data, self._configuration(cmd))
            out[t, self.joint_columns] = cmd
            for s in self.sides:
                p, R = self._pose(s)
                out[t, self.pose_at[s]:self.pose_at[s] + 9] = np.concatenate([p, R[:, 0], R[:, 1]])
        return out

    # -- inverse

    def joint_part(self, hand: np.ndarray) -> np.ndarray:
        """The joint-space channels of hand-space commands (..., dim) -> (..., D), as predicted."""
        return np.asarray(hand)[..., self.joint_columns]

    def to_joint(self, hand: np.ndarray, iterations: int = 10) -> np.ndarray:
        """Hand space (T, dim) -> joint-space commands (T, D): each arm's joints from the inverse
        kinematics of its pose, started from its predicted joints (which keep the arm's
        redundancy where the demonstrations had it); an arm whose pose the solver misses by more
        than `HOLD_BEYOND` keeps its predicted joints."""
        hand = np.atleast_2d(np.asarray(hand, float))
        out = self.joint_part(hand).astype(float)
        model = self.robot.model
        for t, h in enumerate(hand):
            q = self._configuration(out[t])
            pin.framesForwardKinematics(model, self.data, q)
            for s in self.sides:
                a = self.pose_at[s]
                p, R = self._pose(s)
                R_goal = rotation_from_6d(h[a + 3:a + 9])
                if (np.linalg.norm(p - h[a:a + 3]) < TOLERANCE_M
                        and np.linalg.norm(pin.log3(R_goal @ R.T)) < TOLERANCE_RAD):
                    continue                                  # the predicted joints are there already
                res = self.ik.solve(q, s, h[a:a + 3], R_goal,
                                    orientation_weight=ROTATION_WEIGHT, iterations=iterations,
                                    tol_position=TOLERANCE_M, tol_angle=TOLERANCE_RAD)
                if res.position_error < HOLD_BEYOND:
                    out[t, self.arm[s]] = res.q_arm
        return out
