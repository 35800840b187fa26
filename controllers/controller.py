"""The whole-body controller: command vector + measured state -> joint torques, every QP tick.

It smooths the 20 Hz command stream into joint and pelvis references, asks its locomotion
planner (standing balance here; walking plugs in through the same interface) for CoM, feet
and contact references, and solves the whole-body QP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .command import CommandLayout, CommandSanitizer
from .model import RobotModel
from .walking import WalkingConfig, WalkingPlanner
from .wbqp import QpReferences, QpResult, QpWeights, WholeBodyQP


class ReferenceSmoother:
    """Smooth (x, v, a) toward step-like targets without overshoot, within velocity and
    acceleration caps: the velocity follows a braking curve min(v_max, sqrt(2 a_max |e|), w/2 |e|)."""

    def __init__(self, x0: np.ndarray, omega: float, v_max: np.ndarray, a_max: np.ndarray | float = 1e6):
        self.x = np.array(x0, dtype=float)
        self.v = np.zeros_like(self.x)
        self.a = np.zeros_like(self.x)
        self.omega = omega
        self.v_max = np.broadcast_to(v_max, self.x.shape).astype(float)
        self.a_max = np.broadcast_to(a_max, self.x.shape).astype(float)

    def step(self, target: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = target - self.x
        speed = np.minimum(np.minimum(self.v_max, np.sqrt(2.0 * self.a_max * np.abs(e))), 0.5 * self.omega * np.abs(e))
        a = np.clip(self.omega * (np.sign(e) * speed - self.v), -self.a_max, self.a_max)
        v = self.v + a * dt
        self.x = self.x + 0.5 * (self.v + v) * dt
        self.v, self.a = v, a
        return self.x, self.v, self.a


@dataclass
class ControllerConfig:
    dt: float = 0.002                 # QP period (500 Hz)
    smoothing_omega: float = 30.0     # rad/s, command smoother bandwidth
    joint_speed_fraction: float = 0.9  # smoothed references move at most this fraction of v_max
    joint_acc_max: float = 10.0       # rad/s^2, acceleration cap of the smoothed joint references
    joint_speed_max: float = 1.5      # rad/s, absolute speed cap of the smoothed joint references
    move_acc_max: tuple = (0.4, 0.3, 0.5)  # slew rates of vx, vy (m/s^2) and yaw rate (rad/s^2)
    weights: QpWeights | None = None
    walking: WalkingConfig | None = None
    # Joint-task weight per command group: the waist carries the upper body (40 kg on Talos),
    # so the QP must not bend it to chase a CoM error the legs can fix.
    group_weights: dict = field(default_factory=lambda: {"head": 1.0, "waist": 10.0, "manip": 1.0})
    # Slower references for the waist: swinging 40 kg of upper body twists the stance foot.
    group_speed_max: dict = field(default_factory=lambda: {"waist": 0.8})      # rad/s
    group_acc_max: dict = field(default_factory=lambda: {"waist": 4.0})        # rad/s^2


class WholeBodyController:
    """Owns the QP, the command sanitizer and smoothers; `step()` is one 500 Hz tick."""

    def __init__(self, robot: RobotModel, layout: CommandLayout, config: ControllerConfig | None = None):
        self.robot = robot
        self.layout = layout
        self.config = config or ControllerConfig()
        self.qp = WholeBodyQP(robot, self.config.weights)
        self.sanitize = CommandSanitizer(layout)
        self.planner = WalkingPlanner(robot, self.config.walking)
        self.ticks = 0
        spec = robot.spec
        # Command channel -> actuated joint index; gripper openings map affinely onto their joint.
        joint_ch = [(i, robot.joint_index[ch.joint]) for i, ch in enumerate(spec.channels) if ch.joint]
        grip_ch = [(i, robot.joint_index[spec.grippers[ch.gripper].joint], spec.grippers[ch.gripper])
                   for i, ch in enumerate(spec.channels) if ch.gripper]
        self._cmd_idx = np.array([i for i, _ in joint_ch] + [i for i, _, _ in grip_ch], dtype=int)
        self._joint_idx = np.array([j for _, j in joint_ch] + [j for _, j, _ in grip_ch], dtype=int)
        self._scale = np.array([1.0] * len(joint_ch) + [g.open - g.closed for _, _, g in grip_ch])
        self._offset = np.array([0.0] * len(joint_ch) + [g.closed for _, _, g in grip_ch])
        self._cmd_group = [spec.channels[i].group for i in self._cmd_idx]
        # Grippers are servos in the plant (position-controlled, effort-limited): the QP plans their
        # motion with the arm but sends them no torque; `servo_targets()` is what they track.
        self.gripper_joints = np.array([robot.joint_index[g.joint] for g in spec.grippers.values()], dtype=int)
        self.commanded_joints = np.zeros(robot.na, bool)
        self.commanded_joints[self._joint_idx] = True
        self._raw_cmd: np.ndarray | None = None     # last command received, and what it became
        self._cmd = self._target = None
        self.i_height = spec.channel_index("pelvis_height")
        self._move_slice = slice(*spec.group_slices()["move"])
        self.pelvis_z_nominal = self._nominal_pelvis_height()
        self.joint_smoother: ReferenceSmoother | None = None
        self.height_smoother: ReferenceSmoother | None = None
        self.last_result: QpResult | None = None

    def _nominal_pelvis_height(self) -> float:
        q = self.robot.q_nominal
        pin.framesForwardKinematics(self.robot.model, self.robot.data, q)
        return float(self.robot.frame_pose(self.robot.spec.base_body).translation[2])

    def reset(self, q: np.ndarray) -> None:
        """Start the reference smoothers at the measured configuration."""
        c = self.config
        v_cap = np.minimum(c.joint_speed_fraction * self.robot.v_max, c.joint_speed_max)
        a_cap = np.full(self.robot.na, c.joint_acc_max)
        for j, group in zip(self._joint_idx, self._cmd_group):
            v_cap[j] = min(v_cap[j], c.group_speed_max.get(group, np.inf))
            a_cap[j] = min(a_cap[j], c.group_acc_max.get(group, np.inf))
        self.joint_smoother = ReferenceSmoother(q[7:], c.smoothing_omega, v_cap, a_cap)
        self.height_smoother = ReferenceSmoother(np.zeros(1), c.smoothing_omega / 3.0, np.array([0.15]), 0.5)
        self.refs = QpReferences(joint_w=self._joint_weights())
        self._move_vel = np.zeros(3)
        self._i_vel = np.array([self.layout.index(n) for n in ("vx", "vy", "yaw_rate")])

    def _joint_weights(self) -> np.ndarray:
        """Per actuated joint: its command group's weight times the QP's joint weight (0: posture only)."""
        w = np.zeros(self.robot.na)
        w[self._joint_idx] = [self.config.group_weights.get(g, 1.0) * self.qp.w.joint_w for g in self._cmd_group]
        return w

    def joint_targets(self, cmd: np.ndarray) -> np.ndarray:
        """Actuated joint targets from a (sanitized) command; uncommanded joints keep nominal."""
        target = self.robot.q_nominal[7:].copy()
        target[self._joint_idx] = self._offset + self._scale * cmd[self._cmd_idx]
        return target

    def step(self, q: np.ndarray, v: np.ndarray, command: np.ndarray, t: float | None = None) -> np.ndarray:
        """One control tick at time t (default: ticks x dt): actuated joint torques, never NaN."""
        if self.joint_smoother is None:
            self.reset(q)
        t = self.ticks * self.config.dt if t is None else t
        self.ticks += 1
        dt = self.config.dt
        # The stream changes at 20 Hz: sanitize and map a command once, not on every tick.
        if self._raw_cmd is None or not np.array_equal(command, self._raw_cmd, equal_nan=True):
            self._raw_cmd = np.array(command, dtype=float, copy=True)
            self._cmd = self.sanitize(command)
            self._target = self.joint_targets(self._cmd)
        refs = self.refs
        refs.q_ref, refs.v_ref, refs.a_ref = self.joint_smoother.step(self._target, dt)
        dz, vz, _ = self.height_smoother.step(self._cmd[self.i_height:self.i_height + 1], dt)
        refs.pelvis_z, refs.pelvis_vz = self.pelvis_z_nominal + float(dz[0]), float(vz[0])
        t0 = time.perf_counter()
        self.robot.update(q, v)
        t_model = (time.perf_counter() - t0) * 1e6
        move = self._cmd[self._move_slice].copy()
        # Velocity commands are slew-rate limited: a step in the stream becomes a short ramp.
        step = np.asarray(self.config.move_acc_max) * dt
        target = move[:3]
        # Each channel may sit at its limit, but not all at once: the combined demand stays inside
        # the ellipsoid through the limits (a full-speed diagonal would need steps beyond reach).
        lim = np.where(target >= 0, self.layout.high[self._i_vel], -self.layout.low[self._i_vel])
        demand = float(np.linalg.norm(target / np.maximum(lim, 1e-9)))
        if demand > 1.0:
            target = target / demand
        self._move_vel = self._move_vel + np.clip(target - self._move_vel, -step, step)
        move[:3] = self._move_vel
        self.planner.update(t, move, refs, heading_rate=float(self._cmd[self._i_vel[2]]))  # CoM, heading, feet, contacts
        result = self.qp.solve(q, v, refs, model_updated=True)
        result.t_model_us = t_model
        self.last_result = result
        tau = result.tau.copy()
        tau[self.gripper_joints] = 0.0
        return tau

    def servo_targets(self) -> np.ndarray:
        """Position targets of the servo joints (the grippers), in actuated-joint order."""
        target = self.robot.q_nominal[7:].copy() if self._target is None else self._target.copy()
        return target
