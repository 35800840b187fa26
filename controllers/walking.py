"""Walking: a gait state machine feeding the whole-body QP from footsteps and a LIPM MPC.

Phases alternate double support (both soles loaded, weight moving to the next stance foot)
and single support (one sole loaded, the other swinging to its footstep). The MPC is re-solved
from the measured CoM every `mpc_period` (and at every phase change) over the phases predicted
from the current command; the QP tracks its CoM plan, the swing trajectory and the pelvis
heading. Contact switches go through the QP's force ramps: a foot about to lift is unloaded
over the double support, a foot that lands is loaded within `load_time`.
States: stand -> start (first weight shift) -> walk (ds/ss...) -> stop (last steps, back to the
middle) -> stand.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from .footsteps import Footstep, FootstepPlanner, GaitTiming, StepLimits, other_side
from .lipm_mpc import LipmMpc, MpcPlan, SupportSample
from .model import RobotModel
from .rotations import mean_angle, rot2, rot_z, yaw_of
from .support import hull_halfplanes, rectangle_halfplanes
from .swing import SwingTrajectory
from .wbqp import QpReferences

log = logging.getLogger(__name__)


@dataclass
class Phase:
    kind: str                       # "ds" | "ss"
    t0: float
    t1: float
    stance: str | None = None       # ss: the loaded foot; ds: the foot taking the weight
    target: Footstep | None = None  # ss: where the swing foot lands
    role: str = "step"              # ds: "start" | "step" | "stop"


@dataclass
class WalkingConfig:
    limits: StepLimits = field(default_factory=StepLimits)
    timing: GaitTiming = field(default_factory=GaitTiming)
    mpc_dt: float = 0.1
    mpc_horizon: int = 16            # 1.6 s
    mpc_period: float = 0.1          # re-solve at 10 Hz
    zmp_margin: float = 0.02
    load_time: float = 0.05          # s to load a foot that just landed
    landing_depth: float = 0.002     # aim this far below the ground so touchdown is certain
    move_threshold: float = 0.02     # |v| (m/s or rad/s) below which a walk command means stop
    adjust_fraction: float = 0.5     # capture-point step adjustment during the first half of a swing
    adjust_deadband: list[float] = field(default_factory=lambda: [0.10, 0.05])  # m (x, y) past the sole, then moved


class WalkingPlanner:
    """Plans CoM, feet and contacts for the QP from the move command; stands when not walking."""

    def __init__(self, robot: RobotModel, config: WalkingConfig | None = None):
        self.robot = robot
        self.cfg = config or WalkingConfig()
        self.footsteps = FootstepPlanner(self.cfg.limits, self.cfg.timing)
        self.mpc = LipmMpc(self.cfg.mpc_dt, self.cfg.mpc_horizon)
        spec = robot.spec
        self.sides = list(spec.feet)
        self.half_size = spec.foot_half_size
        self.mode = "stand"
        self.phase: Phase | None = None
        self.heading = 0.0                          # commanded heading, integrated while walking
        self.t_heading: float | None = None
        self.feet: dict[str, Footstep] = {}        # where each sole is planted (or lifted from)
        self.ground_z = 0.0
        self.swing: SwingTrajectory | None = None
        self.plan: MpcPlan | None = None          # None: re-solve at the next tick
        self.last_plan: MpcPlan | None = None
        self.t_last_mpc = -np.inf
        self.steps_taken = 0
        self.stand_since = 0.0                     # when the robot last came to a stand
        self.adjusted_steps = 0                    # swings whose landing the capture point moved
        self.step_log: list[dict] = []             # completed footsteps, for studies
        self.mpc_log: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, predicted ZMP, predicted CoM)
        self.velocity = np.zeros(3)

    # -- measured quantities --------------------------------------------------------------
    def _measured_step(self, side: str) -> tuple[Footstep, float]:
        X = self.robot.frame_pose(self.robot.spec.feet[side].sole_frame)
        step = Footstep(side, float(X.translation[0]), float(X.translation[1]), yaw_of(X.rotation))
        return step, float(X.translation[2])

    def _measured_feet(self) -> None:
        for side in self.sides:
            self.feet[side], _ = self._measured_step(side)

    # -- the state machine ----------------------------------------------------------------
    def wants_to_walk(self, move: np.ndarray) -> bool:
        vx, vy, wz, _, walk = move.tolist()
        return walk >= 0.5 and max(abs(vx), abs(vy), abs(wz)) > self.cfg.move_threshold

    def update(self, t: float, move: np.ndarray, refs: QpReferences, heading_rate: float | None = None) -> None:
        """Advance the gait to time t under the command's move group; fill the QP references.

        `heading_rate` (default: the move group's yaw rate) is what the commanded heading
        integrates; the controller passes the unsmoothed command so a turn ends where commanded."""
        self.velocity = np.asarray(move[:3], dtype=float)
        walking = self.wants_to_walk(move)
        if self.mode == "stand":
            if walking:
                self._start(t)
            else:
                self._stand_refs(refs)
                return
        if walking and self.t_heading is not None:
            rate = self.velocity[2] if heading_rate is None else heading_rate
            self.heading += rate * (t - self.t_heading)   # the commanded heading, integrated
        self.t_heading = t
        self._advance(t, walking)
        if self.mode == "stand":
            self._stand_refs(refs)
            return
        if t - self.t_last_mpc >= self.cfg.mpc_period - 1e-9 or self.plan is None:
            self._adjust_step(t)
            self._solve_mpc(t)
        self._walk_refs(t, refs)

    def _start(self, t: float) -> None:
        self._measured_feet()
        _, self.ground_z = self._measured_step(self.sides[0])
        self.heading = mean_angle(self.feet["left"].yaw, self.feet["right"].yaw)
        vy, wz = self.velocity[1], self.velocity[2]
        first_swing = "left" if (vy > 1e-3 or (abs(vy) <= 1e-3 and wz > 1e-3)) else "right"
        timing = self.cfg.timing
        self.phase = Phase("ds", t, t + timing.start_double_support, stance=other_side(first_swing), role="start")
        self.mode = "walk"
        self.plan = None

    def _advance(self, t: float, walking: bool) -> None:
        """Phase transitions whose time has come (at most one per tick)."""
        ph, timing = self.phase, self.cfg.timing
        if t < ph.t1:
            return
        if ph.kind == "ds":
            if ph.role == "stop":
                self.mode, self.phase, self.plan, self.last_plan = "stand", None, None, None
                self.t_heading = None
                self.stand_since = t
                return
            target = self._next_target(ph.stance, walking)
            if target is None:          # the feet are already side by side: finish in the middle
                self.phase = Phase("ds", t, t + timing.stop_double_support, stance=ph.stance, role="stop")
                self.mode = "stop"
            else:
                self._lift_off(t, ph.stance, target)
        else:  # touchdown of the swing foot
            swing = other_side(ph.stance)
            self.feet[swing] = ph.target
            self.steps_taken += 1
            self.step_log.append({"t": t, "side": swing, "x": ph.target.x, "y": ph.target.y, "yaw": ph.target.yaw})
            self.swing = None
            if not walking:
                self.mode = "stop"
            if self.mode == "stop" and self.footsteps.side_by_side(self.feet[ph.stance], self.feet[swing]):
                self.phase = Phase("ds", t, t + timing.stop_double_support, stance=swing, role="stop")
            else:
                self.phase = Phase("ds", t, t + timing.double_support, stance=swing)
        self.plan = None  # re-solve the MPC at every phase change

    def _next_target(self, stance_side: str, walking: bool) -> Footstep | None:
        stance = self.feet[stance_side]
        if walking and self.mode != "stop":
            target, _ = self.footsteps.next_step(stance, self.velocity, self.heading)
            return target
        self.mode = "stop"
        swing = self.feet[other_side(stance_side)]
        if self.footsteps.side_by_side(stance, swing):
            return None
        return self.footsteps.stop_step(stance, self.heading)

    def _lift_off(self, t: float, stance_side: str, target: Footstep) -> None:
        swing_side = other_side(stance_side)
        timing = self.cfg.timing
        start, z0 = self._measured_step(swing_side)
        _, self.ground_z = self._measured_step(stance_side)
        self.swing = SwingTrajectory(start, z0, target, self.ground_z - self.cfg.landing_depth,
                                     timing.single_support, timing.lift_height)
        self.phase = Phase("ss", t, t + timing.single_support, stance=stance_side, target=target)

    # -- prediction for the MPC -----------------------------------------------------------
    def _predicted_phases(self, t: float, horizon_end: float) -> list[tuple[Phase, dict]]:
        """The current phase and the ones the current command would produce, with foot layouts."""
        timing = self.cfg.timing
        feet = dict(self.feet)
        phases = []
        ph = self.phase
        heading = self.heading
        stopping = self.mode == "stop" or not self.wants_to_walk(np.array([*self.velocity, 0.0, 1.0]))
        planner = FootstepPlanner(self.cfg.limits, timing)   # a scratch planner: no clamp counting
        while True:
            phases.append((ph, dict(feet)))
            if ph.t1 >= horizon_end or ph.role == "stop":
                break
            if ph.kind == "ss":
                swing = other_side(ph.stance)
                feet[swing] = ph.target
                if stopping and planner.side_by_side(feet[ph.stance], feet[swing]):
                    ph = Phase("ds", ph.t1, ph.t1 + timing.stop_double_support, stance=swing, role="stop")
                else:
                    ph = Phase("ds", ph.t1, ph.t1 + timing.double_support, stance=swing)
            else:
                stance = feet[ph.stance]
                if stopping:
                    if planner.side_by_side(stance, feet[other_side(ph.stance)]):
                        ph = Phase("ds", ph.t1, ph.t1 + timing.stop_double_support, stance=ph.stance, role="stop")
                        continue
                    target = planner.stop_step(stance, heading)
                else:
                    target, heading = planner.next_step(stance, self.velocity, heading)
                ph = Phase("ss", ph.t1, ph.t1 + timing.single_support, stance=ph.stance, target=target)
        return phases

    def _support_sample(self, ts: float, phases: list[tuple[Phase, dict]]) -> SupportSample:
        margin = self.cfg.zmp_margin
        for k, (ph, feet) in enumerate(phases):
            if ts < ph.t1 or k == len(phases) - 1:
                break
        if ph.kind == "ss":
            stance = feet[ph.stance]
            n, b = rectangle_halfplanes(stance, self.half_size, margin)
            return SupportSample(n, b, stance.xy)
        n, b = hull_halfplanes([feet["left"], feet["right"]], self.half_size, margin)
        mid = 0.5 * (feet["left"].xy + feet["right"].xy)
        if ph.role == "stop":
            s = min(1.0, (ts - ph.t0) / max(0.5 * (ph.t1 - ph.t0), 1e-6))
            zref = (1 - s) * feet[ph.stance].xy + s * mid
        else:
            origin = mid if ph.role == "start" else feet[other_side(ph.stance)].xy
            s = min(1.0, max(0.0, (ts - ph.t0) / max(ph.t1 - ph.t0, 1e-6)))
            zref = (1 - s) * origin + s * feet[ph.stance].xy
        return SupportSample(n, b, zref)

    def _adjust_step(self, t: float) -> None:
        """Capture-point step adjustment: early in a swing, if the capture point predicted at
        touchdown falls well outside the landing sole (beyond a deadband that nominal gaits stay
        inside), move the landing by the excess (within the step limits)."""
        ph, cfg = self.phase, self.cfg
        if ph is None or ph.kind != "ss" or t - ph.t0 > cfg.adjust_fraction * (ph.t1 - ph.t0):
            return
        c, dc, _ = self.robot.com()
        omega = np.sqrt(9.81 / max(0.3, c[2] - self.ground_z))
        stance = self.feet[ph.stance].xy
        xi = c[:2] + dc[:2] / omega
        xi_td = stance + (xi - stance) * np.exp(omega * (ph.t1 - t))
        R = rot2(ph.target.yaw)
        e = R.T @ (xi_td - ph.target.xy)
        hx, hy = self.half_size[0] + cfg.adjust_deadband[0], self.half_size[1] + cfg.adjust_deadband[1]
        excess = e - np.clip(e, [-hx, -hy], [hx, hy])
        if not np.any(excess):
            return
        moved = ph.target.xy + R @ excess
        raw = Footstep(ph.target.side, float(moved[0]), float(moved[1]), ph.target.yaw)
        target = self.footsteps.clamp(self.feet[ph.stance], *self.feet[ph.stance].to_local(raw))
        if np.linalg.norm(target.xy - ph.target.xy) < 1e-4:
            return
        self.adjusted_steps += 1
        ph.target = target
        self.swing.end = target

    def _solve_mpc(self, t: float) -> None:
        robot = self.robot
        c, dc, _ = robot.com()
        # Measured CoM position and velocity; the acceleration continues the previous plan.
        ddc = self.last_plan.evaluate(t)[2] if self.last_plan is not None else np.zeros(2)
        x0 = np.stack([c[:2], dc[:2], ddc])
        dt, N = self.cfg.mpc_dt, self.cfg.mpc_horizon
        phases = self._predicted_phases(t, t + N * dt)
        samples = [self._support_sample(t + (k + 1) * dt, phases) for k in range(N)]
        if self.mode == "stop":
            v_ref = np.zeros(2)
        else:
            v_ref = rot2(self.heading) @ self.velocity[:2]
        plan = self.mpc.solve(t, x0, samples, v_ref, max(0.3, c[2] - self.ground_z))
        self.plan = self.last_plan = plan
        self.t_last_mpc = t
        self.mpc_log.append((t, plan.zmp.copy(), plan.com.copy()))

    # -- references for the QP ------------------------------------------------------------
    def _stand_refs(self, refs: QpReferences) -> None:
        robot = self.robot
        X_WL, X_WR = (robot.frame_pose(f.sole_frame) for f in robot.spec.feet.values())
        refs.com_xy = 0.5 * (X_WL.translation[:2] + X_WR.translation[:2])
        refs.com_xy_vel = np.zeros(2)
        refs.com_xy_acc = np.zeros(2)
        refs.R_WB = rot_z(mean_angle(yaw_of(X_WL.rotation), yaw_of(X_WR.rotation)))
        refs.w_WB = np.zeros(3)
        for side in self.sides:
            refs.in_contact[side] = True
            refs.force_scale[side] = 1.0
        refs.foot_pose.clear()

    def _walk_refs(self, t: float, refs: QpReferences) -> None:
        ph, cfg = self.phase, self.cfg
        c, dc, ddc = self.plan.evaluate(t)
        refs.com_xy, refs.com_xy_vel, refs.com_xy_acc = c, dc, ddc
        refs.foot_pose.clear()
        if ph.kind == "ss":
            swing = other_side(ph.stance)
            refs.in_contact[ph.stance], refs.force_scale[ph.stance] = True, 1.0
            refs.in_contact[swing], refs.force_scale[swing] = False, 0.0
            X_WF, V_WF, A_WF = self.swing.evaluate(t - ph.t0)
            refs.foot_pose[swing] = (X_WF, V_WF, A_WF)
            # The pelvis faces between the stance foot and the swinging foot, continuously.
            yaw = mean_angle(self.feet[ph.stance].yaw, yaw_of(X_WF.rotation))
            yaw_rate = 0.5 * V_WF[5]
        else:
            s = (t - ph.t0) / max(ph.t1 - ph.t0, 1e-6)
            loaded = ph.stance
            unloaded = other_side(loaded)
            refs.in_contact[loaded] = refs.in_contact[unloaded] = True
            refs.force_scale[loaded] = min(1.0, (t - ph.t0) / cfg.load_time) if ph.role != "start" else 1.0
            refs.force_scale[unloaded] = 1.0 if ph.role == "stop" else max(0.0, 1.0 - s)
            yaw, yaw_rate = mean_angle(self.feet["left"].yaw, self.feet["right"].yaw), 0.0
        refs.R_WB = rot_z(yaw)
        refs.w_WB = np.array([0.0, 0.0, yaw_rate])
