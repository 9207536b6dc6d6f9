"""generateControl: time-varying control barrier functions in one small OSQP quadratic program.

Each active proposition contributes one barrier row per literal of its chosen clause:
    b(x, t) = s * h(x) - gamma(t) >= 0
with the exponential-CBF condition  db/dx (f + g u) - dgamma/dt >= -kappa b.  For ``F`` (and the reach
side of ``U``) gamma ramps linearly from the value at (re-)initialisation to a small interior margin at a
target time no later than the deadline; for ``G`` (and the hold side of ``U``) gamma is 0 over the
window (ramping in first if the window has not started and the predicate is false). Because this is
h-based, ``<`` and ``>`` predicates are handled alike (h = rhs - lhs or lhs - rhs).

The QP is  min sum_j w_j (u_j - u_nom_j)^2 + sum(rho2 s_k^2 + rho1 s_k)  s.t.  row_k u + s_k >= rhs_k,
u_min <= u <= u_max, s >= 0: one penalised slack per barrier, so it is never infeasible; a row whose
slack is used is reported. Safety rows outrank liveness rows lexicographically, not only by weight: when
the solution uses slack on a safety row, the safety rows alone are solved, and the full problem again with
each safety slack capped at what the safety rows alone need (``BarrierQP.solve``).
Solvers are set up once per shape (m, rows) and warm-started; only the matrix values and vectors are
updated each step (building matrices costs more than solving).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from osqp.interface import default_algebra

_ALGEBRA = default_algebra()
"""Resolved once: ``osqp.OSQP()`` otherwise tries to import every algebra (cuda, mkl) on each construction,
a third of building a solver for a new QP shape."""

RHO_QUAD = 1.0
RHO_LIN = 1e2
SAFETY_FACTOR = 1e2
"""Safety rows (G, the hold side of U) pay this much more for slack than liveness rows (F, the reach side
of U): when both cannot hold, the robot gives up progress, not safety."""
KAPPA = 2.0
SLACK_TOL = 1e-3


@dataclass(frozen=True)
class Row:
    """One barrier constraint a·u + s >= rhs, with the proposition it came from."""

    prop: str
    a: np.ndarray
    rhs: float
    safety: bool = False


@dataclass(frozen=True)
class QPResult:
    u: np.ndarray
    slack: np.ndarray
    status: str
    ok: bool


class _Solver:
    """An OSQP problem of a fixed shape; values are written into its fixed CSC pattern each step."""

    def __init__(self, m: int, r: int, u_min: np.ndarray, u_max: np.ndarray, safety: tuple[bool, ...],
                 weights: np.ndarray):
        self.m, self.r = m, r
        self.weights = weights
        w = np.array([SAFETY_FACTOR if s else 1.0 for s in safety])
        n = m + r
        # A = [[G (r x m dense), I_r], [I_m, 0], [0, I_r]] in CSC, column by column.
        data, indices, indptr = [], [], [0]
        for j in range(m):
            indices.extend(range(r))
            data.extend([1.0] * r)
            indices.append(r + j)
            data.append(1.0)
            indptr.append(len(indices))
        for k in range(r):
            indices.extend([k, r + m + k])
            data.extend([1.0, 1.0])
            indptr.append(len(indices))
        self.data = np.array(data)
        self.A = sp.csc_matrix((self.data.copy(), np.array(indices), np.array(indptr)), shape=(r + m + r, n))
        self.P = sp.diags(np.r_[2.0 * weights, 2 * RHO_QUAD * w]).tocsc()
        self.l = np.r_[np.zeros(r), u_min, np.zeros(r)]
        self.u = np.r_[np.full(r, np.inf), u_max, np.full(r, np.inf)]
        self.q = np.r_[np.zeros(m), RHO_LIN * w]
        self.solver = osqp.OSQP(algebra=_ALGEBRA)
        self.solver.setup(self.P, self.q, self.A, self.l, self.u, verbose=False, warm_starting=True,
                          polishing=False, eps_abs=1e-4, eps_rel=1e-4, max_iter=20000,
                          adaptive_rho=True)
        # column j of G occupies data[j*(r+1) : j*(r+1)+r]
        self.gslices = [slice(j * (r + 1), j * (r + 1) + r) for j in range(m)]

    def solve(self, G: np.ndarray, rhs: np.ndarray, u_nom: np.ndarray, u_min, u_max,
              slack_cap: np.ndarray | None = None) -> QPResult:
        m, r = self.m, self.r
        for j in range(m):
            self.data[self.gslices[j]] = G[:, j]
        self.l[:r] = rhs
        self.l[r:r + m] = u_min
        self.u[r:r + m] = u_max
        self.u[r + m:] = np.inf if slack_cap is None else slack_cap
        self.q[:m] = -2.0 * self.weights * u_nom
        self.solver.update(q=self.q, l=self.l, u=self.u, Ax=self.data.copy())
        res = self.solver.solve(raise_error=False)
        status = str(res.info.status)
        z = res.x
        finite = z is not None and bool(np.all(np.isfinite(z)))
        ok = status in ("solved", "solved inaccurate") and finite
        if not ok and finite and status.startswith("maximum iterations"):
            # an unfinished iterate is still usable when it meets the constraints (checked here, since
            # OSQP does not promise it): rows with their slacks, and the box
            u_try = np.clip(z[:m], u_min, u_max)
            s_try = np.maximum(z[m:], 0.0)
            ok = bool(np.all(G @ u_try + s_try >= rhs - 1e-3))
        if ok:
            u = np.clip(z[:m], u_min, u_max)
            return QPResult(u, np.maximum(z[m:], 0.0), status, True)
        return QPResult(np.zeros(m), np.zeros(r), status, False)


class BarrierQP:
    """Caches one solver per shape; ``solve`` returns the control closest to u_nom meeting the rows."""

    def __init__(self, u_min: np.ndarray, u_max: np.ndarray, weights: np.ndarray | None = None):
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)
        self.m = len(self.u_min)
        self.weights = np.ones(self.m) if weights is None else np.asarray(weights, float)
        self._solvers: dict[tuple[bool, ...], _Solver] = {}

    def solve(self, rows: list[Row], u_nom: np.ndarray) -> QPResult:
        u_nom = np.clip(u_nom, self.u_min, self.u_max)
        r = len(rows)
        if r == 0:
            return QPResult(u_nom, np.zeros(0), "unconstrained", True)
        shape = tuple(row.safety for row in rows)
        solver = self._solvers.get(shape)
        if solver is None:
            if len(self._solvers) > 256:  # bounded: shapes are few in practice
                self._solvers.clear()
            solver = self._solvers[shape] = _Solver(self.m, r, self.u_min, self.u_max, shape, self.weights)
        G = np.array([row.a for row in rows])
        rhs = np.array([row.rhs for row in rows])
        try:
            res = solver.solve(G, rhs, u_nom, self.u_min, self.u_max)
            if not res.ok:  # a stale warm start can stall ADMM: retry once from a fresh setup
                solver = self._solvers[shape] = _Solver(self.m, r, self.u_min, self.u_max, shape, self.weights)
                res = solver.solve(G, rhs, u_nom, self.u_min, self.u_max)
            if res.ok and any(shape) and not all(shape):
                res = self._safety_first(rows, shape, solver, G, rhs, u_nom, res)
            return res
        except Exception as exc:  # an OSQP internal error must not stop the robot's loop
            return QPResult(np.zeros(self.m), np.zeros(r), f"error: {exc}", False)

    def _safety_first(self, rows: list[Row], shape: tuple[bool, ...], solver: _Solver, G: np.ndarray,
                      rhs: np.ndarray, u_nom: np.ndarray, res: QPResult) -> QPResult:
        """Lexicographic safety: if the solution uses slack on a safety row, re-solve with every safety slack
        capped at what the safety rows need on their own. Why: slack weights alone let a liveness row with a
        large right-hand side (an F ramped in near its deadline: gamma's rate is its gap over the time left)
        buy safety slack, the marginal cost of its own slack growing with it; a liveness pull then moved
        the robot through a barrier that could hold."""
        safe = np.fromiter(shape, bool, len(shape))
        short = _shortfall(G, rhs, res.u)  # exact, from u: OSQP's own slack is loose when a rhs is huge
        worst = float(short[safe].max(initial=0.0))
        if worst <= SLACK_TOL:
            return res
        alone = self.solve([row for row in rows if row.safety], u_nom)
        need = _shortfall(G[safe], rhs[safe], alone.u) if alone.ok else None
        if need is None or float(need.max(initial=0.0)) >= worst - SLACK_TOL:
            return res  # the safety rows cannot do better on their own: nothing was traded
        cap = np.full(len(rows), np.inf)
        cap[safe] = need + 0.5 * SLACK_TOL
        capped = solver.solve(G, rhs, u_nom, self.u_min, self.u_max, cap)
        if capped.ok and float(_shortfall(G, rhs, capped.u)[safe].max(initial=0.0)) <= float(need.max()) + SLACK_TOL:
            return QPResult(capped.u, _shortfall(G, rhs, capped.u), capped.status, True)
        return QPResult(alone.u, _shortfall(G, rhs, alone.u), alone.status + " (safety rows only)", True)


def _shortfall(G: np.ndarray, rhs: np.ndarray, u: np.ndarray) -> np.ndarray:
    """How far each row a u >= rhs is from holding at ``u`` (the slack it needs), exactly."""
    return np.maximum(rhs - G @ u, 0.0)


def max_rate(a: np.ndarray, drift_term: float, u_min: np.ndarray, u_max: np.ndarray) -> float:
    """The fastest dh/dt reachable under the box bounds: drift + sum_j max(a_j u_min_j, a_j u_max_j)."""
    return drift_term + float(np.maximum(a * u_min, a * u_max).sum())


def generate_control(rows: list[Row], u_nom: np.ndarray, qp: BarrierQP) -> QPResult:
    """The paper's generateControl: one QP over the active barriers."""
    return qp.solve(rows, u_nom)
