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
    acceleration caps: the velocity follows a braking curve min(v_max, sqrt(2 a_max |e|), w/2 |e|).
    `omega`, `v_max` and `a_max` are per element or shared."""

    def __init__(self, x0: np.ndarray, omega, v_max, a_max=1e6):
        self.x = np.array(x0, dtype=float)
        self.v = np.zeros_like(self.x)
        self.a = np.zeros_like(self.x)
        shape = self.x.shape
        self.omega = np.broadcast_to(omega, shape).astype(float)
        self.v_max = np.broadcast_to(v_max, shape).astype(float)
        self.a_max = np.broadcast_to(a_max, shape).astype(float)
        self._two_a, self._half_omega = 2.0 * self.a_max, 0.5 * self.omega

    def step(self, target: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = target - self.x
        abs_e = np.abs(e)
        speed = np.minimum(np.minimum(self.v_max, np.sqrt(self._two_a * abs_e)), self._half_omega * abs_e)
        a = np.minimum(np.maximum(self.omega * (np.copysign(speed, e) - self.v), -self.a_max), self.a_max)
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
    # Slew rates of vx, vy (m/s^2) and yaw rate (rad/s^2).
    move_acc_max: list[float] = field(default_factory=lambda: [0.4, 0.3, 0.5])
    weights: QpWeights | None = None
    qp_solver: str = "osqp"           # a name in controllers.qp_solvers.QP_SOLVERS
    qp_solver_settings: dict[str, float | int | bool | str] = field(default_factory=dict)  # solver default overrides
    walking: WalkingConfig | None = None
    # Joint-task weight per command group: the waist carries the upper body (40 kg on Talos),
    # so the QP must not bend it to chase a CoM error the legs can fix.
    group_weights: dict[str, float] = field(default_factory=lambda: {"head": 1.0, "waist": 10.0, "manip": 1.0})
    # Slower references for the waist: swinging 40 kg of upper body twists the stance foot.
    group_speed_max: dict[str, float] = field(default_factory=lambda: {"waist": 0.8})      # rad/s
    group_acc_max: dict[str, float] = field(default_factory=lambda: {"waist": 4.0})        # rad/s^2


class WholeBodyController:
    """Owns the QP, the command sanitizer and smoothers; `step()` is one 500 Hz tick."""

    def __init__(self, robot: RobotModel, layout: CommandLayout, config: ControllerConfig | None = None):
        self.robot = robot
        self.layout = layout
        self.config = config or ControllerConfig()
        self.qp = WholeBodyQP(robot, self.config.weights, solver=self.config.qp_solver,
                              solver_settings=self.config.qp_solver_settings)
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
        self._raw_cmd: bytes | None = None          # last command received (its bytes), and what it became
        self._cmd = self._target = None
        self.i_height = spec.channel_index("pelvis_height")
        self._move_slice = slice(*spec.group_slices()["move"])
        self.pelvis_z_nominal = self._nominal_pelvis_height()
        self.smoother: ReferenceSmoother | None = None   # joint targets and pelvis height
        self.commands_accepted = 0     # distinct commands received (servo targets change only then)
        self.last_result: QpResult | None = None

    def _nominal_pelvis_height(self) -> float:
        q = self.robot.q_nominal
        pin.framesForwardKinematics(self.robot.model, self.robot.data, q)
        return float(self.robot.frame_pose(self.robot.spec.base_body).translation[2])

    def reset(self, q: np.ndarray) -> None:
        """Start the reference smoothers at the measured configuration."""
        c = self.config
        na = self.robot.na
        v_cap = np.minimum(c.joint_speed_fraction * self.robot.v_max, c.joint_speed_max)
        a_cap = np.full(na, c.joint_acc_max)
        for j, group in zip(self._joint_idx, self._cmd_group):
            v_cap[j] = min(v_cap[j], c.group_speed_max.get(group, np.inf))
            a_cap[j] = min(a_cap[j], c.group_acc_max.get(group, np.inf))
        # One smoother for the actuated joints and, as its last element, the pelvis height offset.
        omega = np.append(np.full(na, c.smoothing_omega), c.smoothing_omega / 3.0)
        self.smoother = ReferenceSmoother(np.append(q[7:], 0.0), omega, np.append(v_cap, 0.15), np.append(a_cap, 0.5))
        self.refs = QpReferences(joint_w=self._joint_weights())
        self._move_vel = np.zeros(3)
        self._move_step = np.asarray(c.move_acc_max, dtype=float) * c.dt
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
        if self.smoother is None:
            self.reset(q)
        t = self.ticks * self.config.dt if t is None else t
        self.ticks += 1
        dt = self.config.dt
        # The stream changes at 20 Hz: sanitize and map a command once, not on every tick.
        raw = np.asarray(command, dtype=float).tobytes()
        if raw != self._raw_cmd:
            self._raw_cmd = raw
            self._accept(command)
        refs = self.refs
        x, xd, xdd = self.smoother.step(self._target_ext, dt)
        refs.q_ref, refs.v_ref, refs.a_ref = x[:-1], xd[:-1], xdd[:-1]
        refs.pelvis_z, refs.pelvis_vz = self.pelvis_z_nominal + float(x[-1]), float(xd[-1])
        t0 = time.perf_counter()
        self.robot.update(q, v)
        t_model = (time.perf_counter() - t0) * 1e6
        # Velocity commands are slew-rate limited: a step in the stream becomes a short ramp.
        self._move_vel = self._move_vel + np.minimum(np.maximum(self._move_target - self._move_vel, -self._move_step),
                                                     self._move_step)
        move = self._move.copy()
        move[:3] = self._move_vel
        self.planner.update(t, move, refs, heading_rate=self._heading_rate)  # CoM, heading, feet, contacts
        result = self.qp.solve(q, v, refs, model_updated=True)
        result.t_model_us = t_model
        self.last_result = result
        tau = result.tau.copy()
        tau[self.gripper_joints] = 0.0
        return tau

    def _accept(self, command: np.ndarray) -> None:
        """A new command: sanitize it, map it to joint and pelvis targets and a velocity target."""
        self._cmd = self.sanitize(command)
        self._target = self.joint_targets(self._cmd)
        self.commands_accepted += 1
        self._target_ext = np.append(self._target, self._cmd[self.i_height])
        self._move = self._cmd[self._move_slice].copy()
        target = self._move[:3].copy()
        # Each channel may sit at its limit, but not all at once: the combined demand stays inside
        # the ellipsoid through the limits (a full-speed diagonal would need steps beyond reach).
        lim = np.where(target >= 0, self.layout.high[self._i_vel], -self.layout.low[self._i_vel])
        demand = float(np.linalg.norm(target / np.maximum(lim, 1e-9)))
        self._move_target = target / demand if demand > 1.0 else target
        self._heading_rate = float(self._cmd[self._i_vel[2]])

    def servo_targets(self) -> np.ndarray:
        """Position targets of the servo joints (the grippers), in actuated-joint order."""
        target = self.robot.q_nominal[7:].copy() if self._target is None else self._target.copy()
        return target
