"""QP solvers behind one interface, so the whole-body formulation never knows which one runs it.

A problem is dense and fixed in size (TSID's formulation/solver split):

    minimize 0.5 x' H x + g' x   s.t.   l <= A x <= u,   lb <= x <= ub

Rows with l == u are equalities; infinite bounds (|b| >= INF) switch a row or bound off. The
structural pattern (which entries of H and A may be non-zero) is fixed at set-up; every tick
only values change. `QP_SOLVERS` names the solvers; `make_solver(name)` builds one and says
which names exist when a package is missing or a name is unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

INF = 1e20


@dataclass
class QpProblem:
    """The QP's arrays, preallocated; the formulation writes values into them every tick."""

    H: np.ndarray          # (n, n), symmetric
    g: np.ndarray          # (n,)
    A: np.ndarray          # (m, n)
    l: np.ndarray          # (m,)
    u: np.ndarray          # (m,)
    lb: np.ndarray         # (n,)
    ub: np.ndarray         # (n,)
    H_mask: np.ndarray     # (n, n) bool, entries that may be non-zero
    A_mask: np.ndarray     # (m, n) bool
    bounded: np.ndarray    # indices of the variables that ever have finite bounds

    @classmethod
    def zeros(cls, n: int, m: int, bounded: np.ndarray) -> "QpProblem":
        return cls(np.zeros((n, n)), np.zeros(n), np.zeros((m, n)), np.full(m, -INF), np.full(m, INF),
                   np.full(n, -INF), np.full(n, INF), np.zeros((n, n), bool), np.zeros((m, n), bool),
                   np.asarray(bounded, dtype=int))

    @property
    def n(self) -> int:
        return len(self.g)

    @property
    def m(self) -> int:
        return len(self.l)


@dataclass
class QpSolution:
    x: np.ndarray | None
    ok: bool               # an optimal (or accepted) solution with finite values
    status: str
    iterations: int


class OsqpSolver:
    """OSQP (ADMM, sparse). Bounds become identity rows appended to A; values are scattered into
    OSQP's CSC data arrays through index maps computed once at set-up."""

    name = "osqp"
    # Settings chosen by `haf-drake bench qp` on recorded closed-loop QPs (README, "QP solvers"):
    # a rho update and a termination check every 5 iterations converge a warm start in 10
    # iterations instead of 20, closer to the exact optimum. eps stays 1e-4: at 1e-3 the solve is
    # 10 % faster but the loaded soles slip twice as far (1.2 mm instead of 0.6 mm walking).
    DEFAULTS = dict(eps_abs=1e-4, eps_rel=1e-4, max_iter=4000, polishing=False, warm_starting=True,
                    adaptive_rho=True, adaptive_rho_interval=5, check_termination=5, scaling=0)
    MAX_ITER_PRIM_RES = 0.05   # largest constraint violation accepted from an unconverged iterate

    def __init__(self, **settings):
        import osqp

        self._osqp = osqp
        self.settings = {**self.DEFAULTS, **settings}
        self.max_iter_solves = 0

    def setup(self, prob: QpProblem) -> None:
        n, m, nb = prob.n, prob.m, len(prob.bounded)
        P_mask = np.triu(prob.H_mask)
        A_mask = np.vstack([prob.A_mask, np.zeros((nb, n), bool)])
        A_mask[m + np.arange(nb), prob.bounded] = True
        P, A = sp.csc_matrix(P_mask.astype(float)), sp.csc_matrix(A_mask.astype(float))
        self._P_flat = _csc_flat_index(P, n)
        A_flat = _csc_flat_index(A, n)
        general = A_flat < m * n                     # entries from prob.A, the rest are bound rows
        self._A_pos, self._A_flat = np.flatnonzero(general), A_flat[general]
        self._Px = np.zeros(P.nnz)
        self._Ax = np.ones(A.nnz)                    # bound rows keep their ones
        self._l, self._u = np.empty(m + nb), np.empty(m + nb)
        self._m, self._bounded = m, prob.bounded
        P0 = sp.csc_matrix((np.ones(P.nnz), P.indices, P.indptr), shape=P.shape)
        A0 = sp.csc_matrix((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape)
        self.solver = self._osqp.OSQP()
        self.solver.setup(P0, np.zeros(n), A0, -np.ones(m + nb), np.ones(m + nb), verbose=False, **self.settings)
        # The extension object behind the wrapper: its update and solve skip the wrapper's per-call
        # bookkeeping (bound clipping, info namespaces, four solution copies), about 30 us a tick.
        ext = getattr(self.solver, "_solver", None)
        self._ext = ext if all(hasattr(ext, a) for a in ("update_data_vec", "update_data_mat", "solve")) else None
        self._solved = {int(self._osqp.SolverStatus.OSQP_SOLVED), int(self._osqp.SolverStatus.OSQP_SOLVED_INACCURATE)}
        self._max_iter = int(self._osqp.SolverStatus.OSQP_MAX_ITER_REACHED)

    def solve(self, prob: QpProblem) -> QpSolution:
        np.take(prob.H.ravel(), self._P_flat, out=self._Px)
        self._Ax[self._A_pos] = prob.A.ravel()[self._A_flat]
        m = self._m
        self._l[:m], self._u[:m] = prob.l, prob.u
        self._l[m:], self._u[m:] = prob.lb[self._bounded], prob.ub[self._bounded]
        if self._ext is None:
            self.solver.update(q=prob.g, l=self._l, u=self._u, Px=self._Px, Ax=self._Ax)
            res = self.solver.solve(raise_error=False)
            x, info = res.x, res.info
            status_val = int(info.status_val)
        else:                                 # |bounds| <= INF = 1e20 < OSQP_INFTY: no clipping needed
            ext = self._ext
            ext.update_data_vec(q=prob.g, l=self._l, u=self._u)
            ext.update_data_mat(P_x=self._Px, P_i=None, A_x=self._Ax, A_i=None)
            ext.solve()
            info = ext.info
            status_val = int(info.status_val)
            x = ext.solution.x if status_val in self._solved or status_val == self._max_iter else None
        status = str(info.status)
        finite = x is not None and math.isfinite(x.sum())
        ok = status_val in self._solved and finite
        if not ok and status_val == self._max_iter and finite and info.prim_res < self.MAX_ITER_PRIM_RES:
            # Slow ADMM convergence (a badly conditioned instant), not infeasibility: the iterate
            # satisfies the constraints to within MAX_ITER_PRIM_RES; use it and count it.
            ok = True
            self.max_iter_solves += 1
        return QpSolution(x, ok, status, int(info.iter))

    def limit_iterations(self, n: int) -> None:
        self.solver.update_settings(max_iter=int(n))


class DaqpSolver:
    """DAQP (dual active set, dense). Every variable gets a simple bound (infinite where free);
    equalities are rows with sense 5; the workspace and its working set persist across ticks."""

    name = "daqp"
    DEFAULTS = dict(primal_tol=1e-6, dual_tol=1e-12, iter_limit=1000, eq_reduction=1)
    EQUALITY = 5

    def __init__(self, **settings):
        import daqp

        self._daqp = daqp
        self.settings = {**self.DEFAULTS, **settings}
        self.max_iter_solves = 0

    def setup(self, prob: QpProblem) -> None:
        n, m = prob.n, prob.m
        self._bu, self._bl = np.empty(n + m), np.empty(n + m)
        self._sense = np.zeros(n + m, dtype=np.int32)
        self._fill(prob)
        self.model = self._daqp.Model()
        self.model.setup(prob.H, prob.g, prob.A, self._bu, self._bl, self._sense)
        self.model.settings = self.settings

    def _fill(self, prob: QpProblem) -> None:
        n = prob.n
        self._bu[:n], self._bl[:n] = prob.ub, prob.lb
        self._bu[n:], self._bl[n:] = prob.u, prob.l
        np.minimum(self._bu, 1e30, out=self._bu)
        np.maximum(self._bl, -1e30, out=self._bl)
        self._sense[:] = 0
        self._sense[n:][prob.l == prob.u] = self.EQUALITY

    def solve(self, prob: QpProblem) -> QpSolution:
        self._fill(prob)
        self.model.update(H=prob.H, f=prob.g, A=prob.A, bupper=self._bu, blower=self._bl, sense=self._sense)
        x, _, flag, info = self.model.solve()
        x = np.asarray(x)
        ok = flag >= 1 and math.isfinite(x.sum())
        return QpSolution(x, ok, "solved" if ok else f"daqp exitflag {flag}", int(info["iterations"]))

    def limit_iterations(self, n: int) -> None:
        self.model.settings = {"iter_limit": int(n)}


class ProxqpSolver:
    """ProxQP (proximal augmented Lagrangian, dense, `proxsuite`), with box constraints and a warm
    start from the previous solution."""

    name = "proxqp"
    DEFAULTS = dict(eps_abs=1e-4, eps_rel=0.0, max_iter=1000)

    def __init__(self, **settings):
        from proxsuite import proxqp

        self._proxqp = proxqp
        self.settings = {**self.DEFAULTS, **settings}
        self.max_iter_solves = 0

    def setup(self, prob: QpProblem) -> None:
        px = self._proxqp
        self.qp = px.dense.QP(prob.n, 0, prob.m, box_constraints=True)
        for key, value in self.settings.items():
            setattr(self.qp.settings, key, value)
        self.qp.settings.initial_guess = px.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self.qp.settings.verbose = False
        self.qp.init(prob.H, prob.g, None, None, prob.A, prob.l, prob.u, prob.lb, prob.ub)

    def solve(self, prob: QpProblem) -> QpSolution:
        self.qp.update(H=prob.H, g=prob.g, C=prob.A, l=prob.l, u=prob.u, l_box=prob.lb, u_box=prob.ub,
                       update_preconditioner=False)
        self.qp.solve()
        res = self.qp.results
        x = np.array(res.x)
        ok = res.info.status == self._proxqp.QPSolverOutput.PROXQP_SOLVED and bool(np.all(np.isfinite(x)))
        return QpSolution(x, ok, str(res.info.status).split(".")[-1].lower(), int(res.info.iter))

    def limit_iterations(self, n: int) -> None:
        self.qp.settings.max_iter = int(n)


QP_SOLVERS = {cls.name: cls for cls in (OsqpSolver, DaqpSolver, ProxqpSolver)}


def installed_solvers() -> list[str]:
    """Names of the solvers whose package imports here."""
    out = []
    for name in QP_SOLVERS:
        try:
            make_solver(name)
        except ImportError:
            continue
        out.append(name)
    return out


def make_solver(name: str, **settings):
    """A solver by name; an unknown name lists the valid ones, a missing package names it."""
    if name not in QP_SOLVERS:
        raise ValueError(f"unknown qp_solver {name!r}; valid: {', '.join(QP_SOLVERS)}")
    try:
        return QP_SOLVERS[name](**settings)
    except ImportError as e:
        raise ImportError(f"qp_solver {name!r} needs a package that is not installed ({e})") from e


def _csc_flat_index(M: sp.csc_matrix, n_cols: int) -> np.ndarray:
    """Row-major flat index (row * n_cols + col) of every stored entry, in CSC order."""
    cols = np.repeat(np.arange(M.shape[1]), np.diff(M.indptr))
    return M.indices.astype(np.int64) * n_cols + cols
