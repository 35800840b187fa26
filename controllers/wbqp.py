"""Whole-body QP (TSID style) on OSQP: joint accelerations and foot-corner forces.

Decision variables x = [ddq (nv), f (3 per sole corner, world frame)]. Constraints:
  * floating-base rows of  M ddq + h = S^T tau + Jc^T f  (equalities);
  * stance soles do not accelerate: J_F ddq + drift_F = -Kd v_F (6 rows per foot);
  * friction pyramids and normal-force bounds per corner, the upper bound ramped at switches;
  * torque limits on the actuated rows; joint position limits as acceleration bounds.
Tasks are weighted least squares ||J ddq - b||^2. Torques are recovered from the solution.
The sparsity pattern is fixed at set-up (structural zeros of M and the Jacobians only), so
every tick is an OSQP value update plus a warm-started solve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import pinocchio as pin
import scipy.sparse as sp

from .model import RobotModel

INF = 1e20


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


MAX_ITER_PRIM_RES = 0.05   # largest constraint violation accepted from an unconverged iterate


class WholeBodyQP:
    """Set up once for a robot; `solve(q, v, refs)` gives torques every control tick."""

    def __init__(self, robot: RobotModel, weights: QpWeights | None = None, *, eps: float = 1e-4,
                 max_iter: int = 4000):
        self.robot = robot
        self.w = weights or QpWeights()
        spec = robot.spec
        self.sides = list(spec.feet)
        self.corners = np.array(spec.foot_corners())               # (4, 3) in the sole frame
        self.nc = len(self.sides) * len(self.corners)
        nv, na = robot.nv, robot.na
        self.nv, self.na = nv, na
        self.n = nv + 3 * self.nc
        self.mu = spec.friction
        self.fmax = spec.max_normal_force / len(self.corners)
        self.fmin = spec.min_normal_force / len(self.corners)
        # Row blocks of A.
        self.r_dyn = slice(0, 6)
        self.r_contact = slice(6, 6 + 6 * len(self.sides))
        r = self.r_contact.stop
        self.r_tau = slice(r, r + na); r += na
        self.r_lim = slice(r, r + na); r += na
        self.r_fric = slice(r, r + 5 * self.nc); r += 5 * self.nc
        self.m = r
        nk = 3 * len(self.corners)  # force variables of one sole
        self.force_cols = {side: nv + nk * k + np.arange(nk) for k, side in enumerate(self.sides)}
        self._build_pattern()
        self.solver = osqp.OSQP()
        self.solver.setup(self.P0, np.zeros(self.n), self.A0, -np.ones(self.m), np.ones(self.m),
                          verbose=False, eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=False,
                          warm_starting=True, adaptive_rho=True, check_termination=10, scaling=0)
        self.failures = 0
        self.relaxed_solves = 0       # ticks that needed the joint-limit rows relaxed
        self.max_iter_solves = 0      # ticks that used a max-iteration iterate (tiny residual)
        self.last_tau = np.zeros(na)
        self._H = np.zeros((self.n, self.n))
        self._diag_a, self._diag_v = np.arange(6, nv), np.arange(nv)
        self._diag_f = np.arange(nv, self.n)
        self._fz_rows = [self.r_fric.start + 5 * len(self.corners) * k + 4 + 5 * np.arange(len(self.corners))
                         for k in range(len(self.sides))]
        self._g = np.zeros(self.n)

    # -- sparsity -------------------------------------------------------------------------
    def _structural_masks(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Entries of M and of each sole Jacobian that can be non-zero (union over random states)."""
        rng = np.random.default_rng(0)
        model, data = self.robot.model, self.robot.data
        m_mask = np.zeros((self.nv, self.nv), bool)
        jf = {side: np.zeros((6, self.nv), bool) for side in self.sides}
        for _ in range(3):
            q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
            q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
            v = rng.standard_normal(self.nv)
            self.robot.update(q, v)
            self._m_full = bool(np.allclose(data.M, data.M.T))  # computeAllTerms fills both triangles
            M = np.triu(data.M) + np.triu(data.M, 1).T
            m_mask |= np.abs(M) > 0
            for side, foot in self.robot.spec.feet.items():
                jf[side] |= np.abs(self.robot.frame_jacobian(foot.sole_frame)) > 0
        return m_mask, jf

    def _build_pattern(self) -> None:
        nv, na = self.nv, self.na
        m_mask, foot_masks = self._structural_masks()
        # P: dense ddq block (tasks couple everything), diagonal force block.
        P = np.zeros((self.n, self.n), bool)
        P[:nv, :nv] = True
        P[nv:, nv:] = np.eye(3 * self.nc, dtype=bool)
        P = np.triu(P)
        A = np.zeros((self.m, self.n), bool)
        A[self.r_dyn, :nv] = m_mask[:6]
        A[self.r_tau, :nv] = m_mask[6:]
        for k, side in enumerate(self.sides):
            cols = self.force_cols[side]
            foot_cols = foot_masks[side].any(axis=0)
            A[self.r_dyn, cols] = True
            A[self.r_tau, cols] = np.repeat(foot_cols[6:, None], len(cols), axis=1)
            A[6 + 6 * k: 12 + 6 * k, :nv] = foot_masks[side]
        A[self.r_lim, 6:nv] = np.eye(na, dtype=bool)
        for c in range(self.nc):
            fx, fy, fz = nv + 3 * c, nv + 3 * c + 1, nv + 3 * c + 2
            rows = self.r_fric.start + 5 * c + np.arange(5)
            A[rows[0], [fx, fz]] = True
            A[rows[1], [fx, fz]] = True
            A[rows[2], [fy, fz]] = True
            A[rows[3], [fy, fz]] = True
            A[rows[4], fz] = True
        self.P_mask, self.A_mask = P, A
        # CSC order of the pattern entries, to scatter dense values into OSQP's data arrays.
        Pc = sp.csc_matrix(P.astype(float))
        Ac = sp.csc_matrix(A.astype(float))
        self.P_idx = self._csc_index(Pc)
        self.A_idx = self._csc_index(Ac)
        self.P0 = sp.csc_matrix((np.ones(Pc.nnz), Pc.indices, Pc.indptr), shape=P.shape)
        self.A0 = sp.csc_matrix((np.ones(Ac.nnz), Ac.indices, Ac.indptr), shape=A.shape)
        self.A_dense = np.zeros((self.m, self.n))
        self.l = np.zeros(self.m)
        self.u = np.zeros(self.m)
        # Friction rows are constant: fx - mu fz <= 0, -fx - mu fz <= 0, same for y, fz bounds.
        for c in range(self.nc):
            fx, fy, fz = nv + 3 * c, nv + 3 * c + 1, nv + 3 * c + 2
            r0 = self.r_fric.start + 5 * c
            self.A_dense[r0, [fx, fz]] = [1, -self.mu]
            self.A_dense[r0 + 1, [fx, fz]] = [-1, -self.mu]
            self.A_dense[r0 + 2, [fy, fz]] = [1, -self.mu]
            self.A_dense[r0 + 3, [fy, fz]] = [-1, -self.mu]
            self.A_dense[r0 + 4, fz] = 1.0
            self.l[r0:r0 + 4] = -INF
            self.u[r0:r0 + 4] = 0.0
        self.A_dense[self.r_lim, 6:nv] = np.eye(na)

    @staticmethod
    def _csc_index(M: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
        return M.indices.copy(), cols

    # -- the tick -------------------------------------------------------------------------
    def solve(self, q: np.ndarray, v: np.ndarray, refs: QpReferences, *, model_updated: bool = False) -> QpResult:
        """One tick. Pass model_updated=True when robot.update(q, v) was already called."""
        t0 = time.perf_counter()
        robot, w = self.robot, self.w
        if not model_updated:
            robot.update(q, v)
        data = robot.data
        M = data.M if self._m_full else np.triu(data.M) + np.triu(data.M, 1).T
        h = data.nle
        t1 = time.perf_counter()

        nv, na = self.nv, self.na
        rows_J: list[np.ndarray] = []   # stacked task Jacobians (only tasks with dense rows)
        rows_b: list[np.ndarray] = []
        rows_w: list[np.ndarray] = []

        def add_task(J: np.ndarray, b: np.ndarray, weight: float) -> None:
            rows_J.append(J)
            rows_b.append(b)
            rows_w.append(np.full(len(b), weight))

        # CoM (horizontal).
        c, dc, c_drift = robot.com()
        kd = w.kd(w.com_kp)
        a_com = refs.com_xy_acc + w.com_kp * (refs.com_xy - c[:2]) + kd * (refs.com_xy_vel - dc[:2])
        add_task(data.Jcom[:2], a_com - c_drift[:2], w.com_w)
        # Pelvis orientation and height.
        base = robot.spec.base_body
        J_B = robot.frame_jacobian(base)
        X_WB = robot.frame_pose(base)
        V_B = robot.frame_velocity(base)
        drift_B = robot.frame_drift(base)
        e_rot = pin.log3(refs.R_WB @ X_WB.rotation.T)
        a_rot = w.base_rot_kp * e_rot + w.kd(w.base_rot_kp) * (refs.w_WB - V_B[3:])
        add_task(J_B[3:], a_rot - drift_B[3:], w.base_rot_w)
        a_z = w.pelvis_height_kp * (refs.pelvis_z - X_WB.translation[2]) \
            + w.kd(w.pelvis_height_kp) * (refs.pelvis_vz - V_B[2])
        add_task(J_B[2:3], np.array([a_z - drift_B[2]]), w.pelvis_height_w)

        # Contacts: corner Jacobians once per foot, sole constraints or swing tasks.
        A, l, u = self.A_dense, self.l, self.u
        Jc_all = []
        for k, (side, foot) in enumerate(robot.spec.feet.items()):
            cols = self.force_cols[side]
            frame = foot.sole_frame
            J_F = robot.frame_jacobian(frame)
            R_WF = robot.frame_pose(frame).rotation
            r = self.corners @ R_WF.T                           # corner offsets in world
            Jl, Ja = J_F[:3], J_F[3:]
            Jc = np.empty((len(r), 3, nv))                          # J_lin - [r]x J_ang per corner
            Jc[:, 0] = Jl[0] - (r[:, 1, None] * Ja[2] - r[:, 2, None] * Ja[1])
            Jc[:, 1] = Jl[1] - (r[:, 2, None] * Ja[0] - r[:, 0, None] * Ja[2])
            Jc[:, 2] = Jl[2] - (r[:, 0, None] * Ja[1] - r[:, 1, None] * Ja[0])
            Jc = Jc.reshape(-1, nv)
            Jc_all.append(Jc)
            A[self.r_dyn, cols] = -Jc[:, :6].T
            A[self.r_tau, cols] = -Jc[:, 6:].T
            rows = slice(6 + 6 * k, 12 + 6 * k)
            A[rows, :nv] = J_F
            in_contact = refs.in_contact.get(side, True)
            V_F = robot.frame_velocity(frame)
            drift_F = robot.frame_drift(frame)
            if in_contact:
                l[rows] = u[rows] = -drift_F - w.contact_kd * V_F
            else:
                l[rows], u[rows] = -INF, INF
                pose = refs.foot_pose.get(side)
                if pose is not None:
                    X_WF_ref, V_ref, A_ref = pose
                    X_WF = robot.frame_pose(frame)
                    err = np.concatenate([X_WF_ref.translation - X_WF.translation,
                                          pin.log3(X_WF_ref.rotation @ X_WF.rotation.T)])
                    a_F = A_ref + w.foot_kp * err + w.kd(w.foot_kp) * (V_ref - V_F)
                    add_task(J_F, a_F - drift_F, w.foot_w)
            scale = refs.force_scale.get(side, 1.0 if in_contact else 0.0)
            fz_rows = self._fz_rows[k]
            l[fz_rows] = self.fmin * scale if scale >= 1.0 else 0.0
            u[fz_rows] = self.fmax * scale
        Jc_all = np.vstack(Jc_all)

        J = np.vstack(rows_J)
        b = np.concatenate(rows_b)
        W = np.concatenate(rows_w)
        WJ = J.T * W
        H = self._H
        H[:nv, :nv] = WJ @ J
        g = self._g
        g[:nv] = -(WJ @ b)
        # Joint-space tasks are diagonal: commanded joints and the posture regulariser.
        qa, va = q[7:], v[6:]
        diag = np.full(na, w.posture_w)
        q_post = refs.q_posture if refs.q_posture is not None else robot.q_nominal[7:]
        rhs = w.posture_w * (w.posture_kp * (q_post - qa) - w.kd(w.posture_kp) * va)
        if refs.q_ref is not None:
            kp = refs.joint_kp if refs.joint_kp is not None else np.full(na, w.joint_kp)
            a_ref = refs.a_ref if refs.a_ref is not None else 0.0
            v_ref = refs.v_ref if refs.v_ref is not None else 0.0
            a_j = np.clip(a_ref + kp * (refs.q_ref - qa) + 2.0 * np.sqrt(kp) * (v_ref - va),
                          -w.joint_acc_max, w.joint_acc_max)
            wj = refs.joint_w if refs.joint_w is not None else np.full(na, w.joint_w)
            diag = diag + wj
            rhs = rhs + wj * a_j
        H[self._diag_a, self._diag_a] += diag
        g[6:nv] -= rhs
        H[self._diag_v, self._diag_v] += w.ddq_reg_w
        H[self._diag_f, self._diag_f] = w.force_w

        # Dynamics and torque-limit rows.
        A[self.r_dyn, :nv] = M[:6]
        A[self.r_tau, :nv] = M[6:]
        l[self.r_dyn] = u[self.r_dyn] = -h[:6]
        tau_bias = h[6:] + robot.damping * va
        l[self.r_tau] = -robot.torque_limit - tau_bias
        u[self.r_tau] = robot.torque_limit - tau_bias
        # Joint limits as acceleration bounds over a short horizon.
        hz = w.limit_horizon_s
        drift = qa + va * hz
        lo = np.clip((2.0 / hz**2) * (robot.q_min - drift), -w.max_joint_acc, w.max_joint_acc)
        hi = np.clip((2.0 / hz**2) * (robot.q_max - drift), -w.max_joint_acc, w.max_joint_acc)
        l[self.r_lim] = np.minimum(lo, hi)   # beyond a limit both bounds agree: brake back inside
        u[self.r_lim] = hi

        Px = H[self.P_idx]
        Ax = A[self.A_idx]
        t2 = time.perf_counter()
        self.solver.update(q=g, l=l, u=u, Px=Px, Ax=Ax)
        res = self.solver.solve(raise_error=False)
        ok = res.info.status in ("solved", "solved inaccurate") and res.x is not None and bool(np.all(np.isfinite(res.x)))
        if not ok:
            # A joint racing to its limit may need more braking than the torque bounds allow: retry
            # with the joint-limit rows relaxed (the simulator still enforces the limits).
            self.relaxed_solves += 1
            l2, u2 = l.copy(), u.copy()
            l2[self.r_lim], u2[self.r_lim] = -INF, INF
            self.solver.update(l=l2, u=u2)
            res = self.solver.solve(raise_error=False)
        t3 = time.perf_counter()

        status = res.info.status
        x = res.x
        ok = status in ("solved", "solved inaccurate") and x is not None and bool(np.all(np.isfinite(x)))
        if not ok and status == "maximum iterations reached" and x is not None and res.info.prim_res < MAX_ITER_PRIM_RES:
            # Slow ADMM convergence (a badly conditioned instant), not infeasibility: the iterate
            # satisfies the constraints to within MAX_ITER_PRIM_RES; use it and count it.
            ok = bool(np.all(np.isfinite(x)))
            self.max_iter_solves += ok
        if ok:
            ddq, f = x[:nv], x[nv:]
            tau = M[6:] @ ddq + tau_bias - Jc_all[:, 6:].T @ f
            ok = bool(np.all(np.isfinite(tau)))
        if ok:
            tau = np.clip(tau, -robot.torque_limit, robot.torque_limit)
            self.last_tau = tau
        else:
            self.failures += 1
            ddq, f = np.zeros(nv), np.zeros(3 * self.nc)
            tau = self.fallback_torque(v)
        return QpResult(tau=tau, ddq=ddq, forces=f.reshape(-1, 3), ok=ok, status=status,
                        iterations=res.info.iter, t_model_us=(t1 - t0) * 1e6,
                        t_assembly_us=(t2 - t1) * 1e6, t_solve_us=(t3 - t2) * 1e6)

    def fallback_torque(self, v: np.ndarray) -> np.ndarray:
        """Safe output when OSQP fails: the last good torques plus joint damping, clamped."""
        tau = self.last_tau - 5.0 * v[6:]
        return np.clip(np.nan_to_num(tau), -self.robot.torque_limit, self.robot.torque_limit)
