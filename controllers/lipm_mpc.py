"""Linear-inverted-pendulum MPC on OSQP: CoM jerk over a receding horizon, ZMP inside support.

Per horizontal axis the state is x = [c, dc, ddc] with piecewise-constant jerk u over samples of
`dt`; the ZMP is z = c - (h / g) ddc. Over N samples, Z = Pzs x0 + Pzu U and V = Pvs x0 + Pvu U.
Cost: w_zmp |Z - Z_ref|^2 + w_vel |V - V_ref|^2 + w_jerk |U|^2, both axes together; constraints:
every predicted ZMP inside its support polygon (half-planes, shrunk by a margin). Solved from
the measured CoM state at every call (closed loop), warm started, fixed sparsity.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

GRAVITY = 9.81


@dataclass
class SupportSample:
    """What the ZMP must do at one horizon sample."""

    normals: np.ndarray      # (m, 2)
    b: np.ndarray            # (m,)
    zmp_ref: np.ndarray      # (2,)


@dataclass
class MpcPlan:
    t0: float
    dt: float
    x0: np.ndarray           # (3, 2): [c, dc, ddc] per axis at t0
    jerk: np.ndarray         # (N, 2)
    zmp: np.ndarray          # (N, 2) predicted ZMP at the end of each sample
    com: np.ndarray          # (N, 2) predicted CoM
    ok: bool
    solve_ms: float

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CoM position, velocity, acceleration (2 each) at time t >= t0 along the plan."""
        tau = max(0.0, t - self.t0)
        x = self.x0.copy()
        k = 0
        while tau > self.dt and k < len(self.jerk) - 1:
            x = _step(x, self.jerk[k], self.dt)
            tau -= self.dt
            k += 1
        x = _step(x, self.jerk[min(k, len(self.jerk) - 1)], tau)
        return x[0], x[1], x[2]


def _step(x: np.ndarray, u: np.ndarray, T: float) -> np.ndarray:
    c, dc, ddc = x
    return np.array([c + dc * T + ddc * T**2 / 2 + u * T**3 / 6, dc + ddc * T + u * T**2 / 2, ddc + u * T])


class LipmMpc:
    def __init__(self, dt: float = 0.1, horizon: int = 16, max_planes: int = 8, w_zmp: float = 1.0,
                 w_vel: float = 0.05, w_jerk: float = 1e-4):
        self.dt, self.N, self.m = dt, horizon, max_planes
        self.w_zmp, self.w_vel, self.w_jerk = w_zmp, w_vel, w_jerk
        self.height: float | None = None
        self.failures = 0
        self.solve_ms: list[float] = []
        # Constraint pattern: row r = k m + i (sample k, half-plane i) touches ux[j], uy[j] for j <= k.
        N, m = self.N, self.m
        K, I, J, AX = [], [], [], []
        for k in range(N):
            for i in range(m):
                for j in range(k + 1):
                    for ax in range(2):
                        K.append(k), I.append(i), J.append(j), AX.append(ax)
        K, I, J, AX = map(np.array, (K, I, J, AX))
        rows, cols = K * m + I, AX * N + J
        order = np.lexsort((rows, cols))                 # CSC order: by column, then row
        self._K, self._I, self._J, self._AX = K[order], I[order], J[order], AX[order]
        self._A0 = sp.csc_matrix((np.ones(len(rows)), (rows[order], cols[order])), shape=(N * m, 2 * N))
        self._solver: osqp.OSQP | None = None

    def _matrices(self, h: float) -> None:
        N, T = self.N, self.dt
        A = np.array([[1, T, T**2 / 2], [0, 1, T], [0, 0, 1]])
        B = np.array([T**3 / 6, T**2 / 2, T])
        C = {"z": np.array([1.0, 0.0, -h / GRAVITY]), "v": np.array([0.0, 1.0, 0.0]), "c": np.array([1.0, 0.0, 0.0])}
        powers = [np.eye(3)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        Ps = {key: np.array([row @ powers[k + 1] for k in range(N)]) for key, row in C.items()}
        Pu = {key: np.zeros((N, N)) for key in C}
        for k in range(N):
            for j in range(k + 1):
                g = powers[k - j] @ B
                for key, row in C.items():
                    Pu[key][k, j] = row @ g
        self.Pzs, self.Pvs, self.Pcs = Ps["z"], Ps["v"], Ps["c"]
        self.Pzu, self.Pvu, self.Pcu = Pu["z"], Pu["v"], Pu["c"]
        Ha = self.w_zmp * self.Pzu.T @ self.Pzu + self.w_vel * self.Pvu.T @ self.Pvu + self.w_jerk * np.eye(N)
        self.P = sp.csc_matrix(np.triu(np.kron(np.eye(2), Ha)))
        self.height = h

    def solve(self, t0: float, x0: np.ndarray, samples: list[SupportSample], v_ref: np.ndarray,
              height: float) -> MpcPlan:
        """x0: (3, 2) CoM [c, dc, ddc] per axis; samples: N support samples; v_ref: (N, 2) or (2,)."""
        t_start = time.perf_counter()
        N, m = self.N, self.m
        if len(samples) != N:
            raise ValueError(f"need {N} support samples, got {len(samples)}")
        rebuild = self.height is None or abs(height - self.height) > 1e-3
        if rebuild:
            self._matrices(height)
        zref = np.array([s.zmp_ref for s in samples])
        vref = np.broadcast_to(np.asarray(v_ref, dtype=float), (N, 2))
        z_free = self.Pzs @ x0                                  # (N, 2): ZMP with zero jerk
        v_free = self.Pvs @ x0
        q = np.concatenate([self.w_zmp * self.Pzu.T @ (z_free[:, ax] - zref[:, ax])
                            + self.w_vel * self.Pvu.T @ (v_free[:, ax] - vref[:, ax]) for ax in range(2)])
        # ZMP constraints n . (z_free + Pzu U) <= b; unused half-plane slots stay unbounded.
        normals = np.zeros((N, m, 2))
        u = np.full((N, m), np.inf)
        for k, s in enumerate(samples):
            cnt = min(len(s.b), m)
            normals[k, :cnt] = s.normals[:cnt]
            u[k, :cnt] = s.b[:cnt] - s.normals[:cnt] @ z_free[k]
        Ax = normals[self._K, self._I, self._AX] * self.Pzu[self._K, self._J]
        l = np.full(N * m, -np.inf)
        u = u.reshape(-1)
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(self.P, q, self._A0, l, u, verbose=False, eps_abs=1e-5, eps_rel=1e-5,
                               polishing=False, warm_starting=True, max_iter=4000)
            self._solver.update(Ax=Ax)
        else:
            if rebuild:
                self._solver.update(Px=self.P.data)
            self._solver.update(q=q, l=l, u=u, Ax=Ax)
        res = self._solver.solve(raise_error=False)
        ok = (res.info.status in ("solved", "solved inaccurate") and res.x is not None
              and bool(np.all(np.isfinite(res.x))))
        if ok:
            U = res.x.reshape(2, N).T
        else:
            self.failures += 1
            U = np.zeros((N, 2))
        zmp = z_free + self.Pzu @ U
        com = self.Pcs @ x0 + self.Pcu @ U
        ms = (time.perf_counter() - t_start) * 1e3
        self.solve_ms.append(ms)
        return MpcPlan(t0, self.dt, x0.copy(), U, zmp, com, ok, ms)
