"""Whole-body QP (TSID style): joint accelerations and foot-corner forces.

Decision variables x = [ddq (nv), f (3 per sole corner, world frame)]. Constraints:
  * floating-base rows of  M ddq + h = S^T tau + Jc^T f  (equalities);
  * stance soles do not accelerate: J_F ddq + drift_F = -Kd v_F (6 rows per foot);
  * friction pyramids and normal-force bounds per corner, the upper bound ramped at switches;
  * torque limits on the actuated rows; joint position limits as acceleration bounds.
Tasks are weighted least squares ||J ddq - b||^2, stacked into one Jacobian. Torques are
recovered from the solution. The formulation writes values into preallocated dense arrays (a
`QpProblem`) whose structural pattern is fixed at set-up; which solver runs it (OSQP by
default, or a dense one) is a setting (`qp_solvers.QP_SOLVERS`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .model import LWA, RobotModel
from .qp_solvers import INF, QpProblem, make_solver


@dataclass
class QpWeights:
    """Task weights and gains (acceleration-level PD: a = a_ref + Kp e + Kd de, Kd = 2 sqrt(Kp))."""

    com_kp: float = 100.0
    com_w: float = 1000.0
    base_rot_kp: float = 200.0
    base_rot_w: float = 20.0
    pelvis_height_kp: float = 150.0
    pelvis_height_w: float = 100.0
    foot_kp: float = 400.0
    foot_w: float = 100.0
    joint_kp: float = 900.0
    joint_w: float = 1.0
    joint_acc_max: float = 60.0   # rad/s^2: a joint that cannot follow (torque bound) must not
                                  # outweigh balance, so its PD demand saturates
    posture_kp: float = 25.0
    posture_w: float = 0.01
    force_w: float = 1e-5
    ddq_reg_w: float = 1e-6
    contact_kd: float = 20.0
    limit_horizon_s: float = 0.05
    max_joint_acc: float = 2000.0

    @staticmethod
    def kd(kp: float) -> float:
        return 2.0 * np.sqrt(kp)


@dataclass
class QpReferences:
    """What the QP tracks this tick. Joint arrays are over the actuated joints (Pinocchio order)."""

    com_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_xy_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_xy_acc: np.ndarray = field(default_factory=lambda: np.zeros(2))
    R_WB: np.ndarray = field(default_factory=lambda: np.eye(3))  # desired pelvis orientation
    w_WB: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pelvis_z: float = 1.0
    pelvis_vz: float = 0.0
    q_ref: np.ndarray | None = None
    v_ref: np.ndarray | None = None
    a_ref: np.ndarray | None = None
    joint_w: np.ndarray | None = None       # per-joint task weight (0: posture only)
    joint_kp: np.ndarray | None = None
    q_posture: np.ndarray | None = None
    foot_pose: dict = field(default_factory=dict)   # side -> (X_WF pin.SE3, twist(6), acc(6)) for swing
    force_scale: dict = field(default_factory=dict)  # side -> [0, 1] max-normal-force ramp
    in_contact: dict = field(default_factory=dict)   # side -> bool (contact constraint on)


@dataclass
class QpResult:
    tau: np.ndarray
    ddq: np.ndarray
    forces: np.ndarray          # (n_corners, 3), world frame
    ok: bool
    status: str
    iterations: int
    t_model_us: float
    t_assembly_us: float
    t_solve_us: float


class WholeBodyQP:
    """Set up once for a robot; `solve(q, v, refs)` gives torques every control tick.

    Args:
        robot: the Pinocchio model and its spec.
        weights: task weights and gains.
        solver: which QP solver runs the formulation (a name in `qp_solvers.QP_SOLVERS`).
        solver_settings: overrides of that solver's default settings.
    """

    def __init__(self, robot: RobotModel, weights: QpWeights | None = None, *, solver: str = "osqp",
                 solver_settings: dict | None = None):
        self.robot = robot
        self.w = weights or QpWeights()
        spec = robot.spec
        self.sides = list(spec.feet)
        self.corners = np.array(spec.foot_corners())               # (nk, 3) in the sole frame
        nf, nk = len(self.sides), len(self.corners)
        nv, na = robot.nv, robot.na
        self.nv, self.na, self.nc = nv, na, nf * nk
        self.n = nv + 3 * self.nc
        self.fmax = spec.max_normal_force / nk
        self.fmin = spec.min_normal_force / nk
        # Rows of A: the dynamics M ddq - Jc^T f (6 floating-base equalities, then the actuated rows
        # bounded by the torque limits), the sole constraints (6 a foot), friction pyramids (4 a corner).
        self.r_tau = slice(6, nv)
        self.r_contact = slice(nv, nv + 6 * nf)
        self.r_fric = slice(self.r_contact.stop, self.r_contact.stop + 4 * self.nc)
        self.m = self.r_fric.stop
        self.i_fz = nv + 3 * np.arange(self.nc) + 2                  # normal-force variables
        self.prob = QpProblem.zeros(self.n, self.m, np.concatenate([np.arange(6, nv), self.i_fz]))
        self._frames = [robot.frame[f.sole_frame] for f in spec.feet.values()]
        self._base = robot.frame[spec.base_body]
        # Per-tick scratch: sole Jacobians and rotations, the stacked task rows (CoM xy, pelvis
        # orientation, pelvis height, then a 6D task per swinging foot).
        self._J_F = np.zeros((nf, 6, nv))
        self._R_WF = np.zeros((nf, 3, 3))
        self._S_corner = np.array([pin.skew(c) for c in self.corners])[None]   # (1, nk, 3, 3)
        self._Jt = np.zeros((6 + 6 * nf, nv))
        self._bt = np.zeros(6 + 6 * nf)
        self._wt = np.zeros(6 + 6 * nf)
        w = self.w
        self._wt[:6] = [w.com_w, w.com_w, w.base_rot_w, w.base_rot_w, w.base_rot_w, w.pelvis_height_w]
        self._posture_diag = np.full(na, w.posture_w)
        self._posture_kp_w, self._posture_kd_w = w.posture_w * w.posture_kp, w.posture_w * w.kd(w.posture_kp)
        self._diag_a = (np.arange(6, nv) * (self.n + 1))              # flat indices into H
        self._diag_v = (np.arange(nv) * (self.n + 1))
        self._build_pattern()
        self.solver = make_solver(solver, **(solver_settings or {}))
        self.solver.setup(self.prob)
        self.failures = 0
        self.relaxed_solves = 0       # ticks that needed the joint-limit rows relaxed
        self.last_tau = np.zeros(na)

    @property
    def max_iter_solves(self) -> int:
        """Ticks that used an unconverged iterate with a tiny residual (OSQP only)."""
        return self.solver.max_iter_solves

    # -- set-up ---------------------------------------------------------------------------
    def _structural_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Entries of M and of the sole Jacobians that can be non-zero (union over random states)."""
        rng = np.random.default_rng(0)
        model, data = self.robot.model, self.robot.data
        m_mask = np.zeros((self.nv, self.nv), bool)
        jf = np.zeros((len(self.sides), 6, self.nv), bool)
        for _ in range(3):
            q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
            q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
            self.robot.update(q, rng.standard_normal(self.nv))
            if not np.allclose(data.M, data.M.T):
                raise RuntimeError("this Pinocchio fills one triangle of M only; the QP needs both")
            m_mask |= np.abs(data.M) > 0
            for k, frame in enumerate(self._frames):
                jf[k] |= np.abs(pin.getFrameJacobian(model, data, frame, LWA)) > 0
        return m_mask, jf

    def _build_pattern(self) -> None:
        nv, nk, prob = self.nv, len(self.corners), self.prob
        m_mask, jf = self._structural_masks()
        prob.H_mask[:nv, :nv] = True                                 # tasks couple every ddq
        prob.H_mask[nv:, nv:] = np.eye(3 * self.nc, dtype=bool)
        prob.H[nv:, nv:] = self.w.force_w * np.eye(3 * self.nc)
        A = prob.A_mask
        A[:nv, :nv] = m_mask
        for k in range(len(self.sides)):
            cols = nv + 3 * nk * k + np.arange(3 * nk)
            A[:6, cols] = True
            A[6:nv, cols] = jf[k].any(axis=0)[6:, None]
            A[nv + 6 * k: nv + 6 * k + 6, :nv] = jf[k]
        # Friction pyramids are constant: +-fx - mu fz <= 0, +-fy - mu fz <= 0.
        mu = self.robot.spec.friction
        for c in range(self.nc):
            fx, fy, fz = nv + 3 * c + np.arange(3)
            r = self.r_fric.start + 4 * c
            for i, (col, sign) in enumerate(((fx, 1), (fx, -1), (fy, 1), (fy, -1))):
                prob.A[r + i, [col, fz]] = [sign, -mu]
                A[r + i, [col, fz]] = True
        prob.l[self.r_fric], prob.u[self.r_fric] = -INF, 0.0

    # -- the tick -------------------------------------------------------------------------
    def solve(self, q: np.ndarray, v: np.ndarray, refs: QpReferences, *, model_updated: bool = False) -> QpResult:
        """One tick. Pass model_updated=True when robot.update(q, v) was already called."""
        t0 = time.perf_counter()
        robot, w, prob = self.robot, self.w, self.prob
        if not model_updated:
            robot.update(q, v)
        model, data = robot.model, robot.data
        t1 = time.perf_counter()
        nv = self.nv
        Jt, bt, wt = self._Jt, self._bt, self._wt

        # CoM (horizontal), pelvis orientation and height.
        c, dc = data.com[0], data.vcom[0]
        kd = w.kd(w.com_kp)
        Jt[0:2] = data.Jcom[:2]
        bt[0:2] = refs.com_xy_acc + w.com_kp * (refs.com_xy - c[:2]) + kd * (refs.com_xy_vel - dc[:2]) \
            - data.acom[0][:2]
        J_B = pin.getFrameJacobian(model, data, self._base, LWA)
        X_WB = data.oMf[self._base]
        V_B = pin.getFrameVelocity(model, data, self._base, LWA).vector
        drift_B = pin.getFrameClassicalAcceleration(model, data, self._base, LWA).vector
        Jt[2:5] = J_B[3:]
        Jt[5] = J_B[2]
        bt[2:5] = w.base_rot_kp * pin.log3(refs.R_WB @ X_WB.rotation.T) \
            + w.kd(w.base_rot_kp) * (refs.w_WB - V_B[3:]) - drift_B[3:]
        bt[5] = w.pelvis_height_kp * (refs.pelvis_z - X_WB.translation[2]) \
            + w.kd(w.pelvis_height_kp) * (refs.pelvis_vz - V_B[2]) - drift_B[2]

        # Soles: contact constraints with force bounds, or a swing task.
        J_F, R_WF = self._J_F, self._R_WF
        l, u, lb, ub = prob.l, prob.u, prob.lb, prob.ub
        nk = len(self.corners)
        for k, side in enumerate(self.sides):
            frame = self._frames[k]
            J_F[k] = pin.getFrameJacobian(model, data, frame, LWA)
            X_WF = data.oMf[frame]
            R_WF[k] = X_WF.rotation
            V_F = pin.getFrameVelocity(model, data, frame, LWA).vector
            drift_F = pin.getFrameClassicalAcceleration(model, data, frame, LWA).vector
            rows = slice(nv + 6 * k, nv + 6 * k + 6)
            task = slice(6 + 6 * k, 12 + 6 * k)
            in_contact = refs.in_contact.get(side, True)
            pose = None if in_contact else refs.foot_pose.get(side)
            if in_contact:
                l[rows] = u[rows] = -drift_F - w.contact_kd * V_F
            else:
                l[rows], u[rows] = -INF, INF
            if pose is None:
                wt[task] = 0.0
            else:
                X_WF_ref, V_ref, A_ref = pose
                err = np.concatenate([X_WF_ref.translation - X_WF.translation,
                                      pin.log3(X_WF_ref.rotation @ X_WF.rotation.T)])
                Jt[task] = J_F[k]
                bt[task] = A_ref + w.foot_kp * err + w.kd(w.foot_kp) * (V_ref - V_F) - drift_F
                wt[task] = w.foot_w
            scale = refs.force_scale.get(side, 1.0 if in_contact else 0.0)
            fz = self.i_fz[nk * k: nk * (k + 1)]
            lb[fz] = self.fmin * scale if scale >= 1.0 else 0.0
            ub[fz] = self.fmax * scale
        # Corner Jacobians, all at once: J_lin - [R c]x J_ang = J_lin - R [c]x R^T J_ang.
        T = np.matmul(R_WF.transpose(0, 2, 1), J_F[:, 3:])[:, None]          # (nf, 1, 3, nv)
        Jc = (J_F[:, None, :3] - np.matmul(R_WF[:, None], np.matmul(self._S_corner, T))).reshape(-1, nv)

        # Cost: the stacked tasks in one product, plus the diagonal joint-space terms.
        H, g = prob.H, prob.g
        WJ = Jt.T * wt
        H[:nv, :nv] = WJ @ Jt
        g[:nv] = -(WJ @ bt)
        qa, va = q[7:], v[6:]
        q_post = refs.q_posture if refs.q_posture is not None else robot.q_nominal[7:]
        diag = self._posture_diag.copy()
        rhs = self._posture_kp_w * (q_post - qa) - self._posture_kd_w * va
        if refs.q_ref is not None:
            kp = refs.joint_kp if refs.joint_kp is not None else w.joint_kp
            a_ref = refs.a_ref if refs.a_ref is not None else 0.0
            v_ref = refs.v_ref if refs.v_ref is not None else 0.0
            a_j = a_ref + kp * (refs.q_ref - qa) + 2.0 * np.sqrt(kp) * (v_ref - va)
            a_j = np.minimum(np.maximum(a_j, -w.joint_acc_max), w.joint_acc_max)
            wj = refs.joint_w if refs.joint_w is not None else w.joint_w
            diag += wj
            rhs += wj * a_j
        Hf = H.reshape(-1)
        Hf[self._diag_a] += diag
        Hf[self._diag_v] += w.ddq_reg_w
        g[6:nv] -= rhs

        # Dynamics rows (floating base = 0, actuated within the torque limits), joint limits.
        A = prob.A
        A[:nv, :nv] = data.M
        A[:nv, nv:] = -Jc.T
        A[self.r_contact, :nv] = J_F.reshape(-1, nv)
        h = robot.h
        l[:6] = u[:6] = -h[:6]
        tau_bias = h[6:] + robot.damping * va
        l[self.r_tau] = -robot.torque_limit - tau_bias
        u[self.r_tau] = robot.torque_limit - tau_bias
        hz, amax = w.limit_horizon_s, w.max_joint_acc
        drift = qa + va * hz
        lo = np.minimum(np.maximum((2.0 / hz**2) * (robot.q_min - drift), -amax), amax)
        hi = np.minimum(np.maximum((2.0 / hz**2) * (robot.q_max - drift), -amax), amax)
        np.minimum(lo, hi, out=lb[6:nv])   # beyond a limit both bounds agree: brake back inside
        ub[6:nv] = hi

        t2 = time.perf_counter()
        sol = self.solver.solve(prob)
        if not sol.ok:
            # A joint racing to its limit may need more braking than the torque bounds allow: retry
            # with the joint-limit bounds relaxed (the simulator still enforces the limits).
            self.relaxed_solves += 1
            lb[6:nv], ub[6:nv] = -INF, INF
            sol = self.solver.solve(prob)
        t3 = time.perf_counter()

        ok, x = sol.ok, sol.x
        if ok:
            tau = A[self.r_tau] @ x + tau_bias
            ok = math.isfinite(tau.sum())
        if ok:
            ddq, f = x[:nv], x[nv:]
            tau = np.minimum(np.maximum(tau, -robot.torque_limit), robot.torque_limit)
            self.last_tau = tau
        else:
            self.failures += 1
            ddq, f = np.zeros(nv), np.zeros(3 * self.nc)
            tau = self.fallback_torque(v)
        return QpResult(tau=tau, ddq=ddq, forces=f.reshape(-1, 3), ok=ok, status=sol.status,
                        iterations=sol.iterations, t_model_us=(t1 - t0) * 1e6,
                        t_assembly_us=(t2 - t1) * 1e6, t_solve_us=(t3 - t2) * 1e6)

    def fallback_torque(self, v: np.ndarray) -> np.ndarray:
        """Safe output when the solver fails: the last good torques plus joint damping, clamped."""
        tau = self.last_tau - 5.0 * v[6:]
        return np.clip(np.nan_to_num(tau), -self.robot.torque_limit, self.robot.torque_limit)
