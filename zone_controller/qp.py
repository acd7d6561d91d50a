"""The constrained GPC step as a QP (paper eq. 16–17), solved by daqp (default) or clarabel.

Standard form: min ½ zᵀPz + qᵀz  s.t.  A z ≤ b row by row. The decision is z = [Δu_f (n_ctrl,), σ]
with σ ≥ 0 the slack of the soft output constraints (penalised by ρ₁σ + ρ₂σ²; absent when there are
none).

The constraint matrix depends only on the zone's own model, so one solver per Hessian (normal and
eq. 11 disturbance mode) is built once, and every step only updates q and b:

* ``"daqp"`` (default): a dual active-set solver for small dense QPs (``daqp.Model``, ``update(f, bupper)``);
* ``"clarabel"``: an interior-point solver (presolve off for data updates; clarabel's cone form
  A z + s = b, s ≥ 0).

On the QPs a 100-office building really solves (benchmarks/qp_solvers.py, 3,000 QPs of 20 moves
and 40 rows) daqp takes ~15 µs median against ~430 µs for clarabel, and agrees with quadprog (an
exact active-set method) where clarabel differs by its interior-point tolerance (max |Δz| 2.6e-3 K,
optimal costs equal to 7e-9 relative). The only module of the zones that imports a QP solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import clarabel
import daqp
import numpy as np
import scipy.sparse as sp

__all__ = ["BACKENDS", "QpResult", "QpSolver"]

BACKENDS = ("daqp", "clarabel")
_DAQP_BIG = 1e20  # a q or b entry this large is refused (daqp's infinity is 1e30)
_FEAS_TOL = 1e-6  # relative primal feasibility of an accepted daqp solution
_OK = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}
# daqp's exit flags (its documentation, "parameters"), named as clarabel's statuses where they agree
_DAQP_STATUS = {
    1: "Solved",
    2: "Solved",  # optimal with soft constraints: daqp's own, unused here
    -1: "PrimalInfeasible",
    -2: "Cycling",
    -3: "DualInfeasible",  # unbounded
    -4: "MaxIterations",
    -5: "NonConvex",
    -6: "OverdeterminedInitial",  # an overdetermined initial active set
}


@dataclass(frozen=True, slots=True)
class QpResult:
    """x (n,) the moves (without slack), z the duals (n_rows,; >= 0, P x + q + Aᵀz = 0 at the optimum),
    status name, solve time [s]."""

    x: np.ndarray
    slack: float
    z: np.ndarray
    status: str
    ok: bool
    solve_s: float


class QpSolver:
    """min ½xᵀHx + qᵀx (+ soft slack) s.t. A_hard x ≤ b_hard, A_soft x − σ ≤ b_soft, σ ≥ 0.

    Parameters
    ----------
    hessians : dict of str → (n, n) ndarray
        One positive-definite Hessian per mode (e.g. "normal", "dist").
    a_hard : (m_h, n) ndarray
    a_soft : (m_s, n) ndarray, may have zero rows
    slack_weight : (ρ₁, ρ₂) linear and quadratic penalty of σ
    backend : ``"daqp"`` or ``"clarabel"``
    """

    def __init__(
        self,
        hessians: dict[str, np.ndarray],
        a_hard: np.ndarray,
        a_soft: np.ndarray,
        slack_weight: tuple[float, float] = (1e5, 1e5),
        backend: str = "daqp",
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown QP backend {backend!r} (backends: {', '.join(BACKENDS)})")
        self.backend = backend
        n = a_hard.shape[1]
        self.n = n
        self.m_hard = a_hard.shape[0]
        self.m_soft = a_soft.shape[0]
        self.soft = self.m_soft > 0
        nz = n + (1 if self.soft else 0)
        self.nz = nz
        if self.soft:
            a = np.zeros((self.m_hard + self.m_soft + 1, nz))
            a[: self.m_hard, :n] = a_hard  # hard input limits (Tu box, |ΔTu|)
            a[self.m_hard : self.m_hard + self.m_soft, :n] = a_soft  # soft output limits …
            a[self.m_hard : self.m_hard + self.m_soft, n] = -1.0  # … relaxed by the slack σ
            a[-1, n] = -1.0  # σ ≥ 0
        else:
            a = np.asarray(a_hard, dtype=float)
        self.a = a
        self.rho1, self.rho2 = slack_weight
        self._q = np.zeros(nz)
        self._b = np.zeros(a.shape[0])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # data updates need presolve off
        settings.max_iter = 100
        self._solvers: dict[str, clarabel.DefaultSolver] = {}
        self._models: dict[str, daqp.Model] = {}
        self._p: dict[str, np.ndarray] = {}
        if self.soft:
            self._q[n] = self.rho1
        a_csc = sp.csc_matrix(a)
        for mode, h in hessians.items():
            p = np.zeros((nz, nz))
            p[:n, :n] = h
            if self.soft:
                p[n, n] = 2.0 * self.rho2
            self._p[mode] = p
            if backend == "daqp":
                continue  # set up at its first solve (daqp.Model.setup takes the data)
            p_csc = sp.triu(sp.csc_matrix(p)).tocsc()
            self._solvers[mode] = clarabel.DefaultSolver(
                p_csc,
                self._q.copy(),
                a_csc,
                self._b.copy() + 1.0,
                [clarabel.NonnegativeConeT(a.shape[0])],
                settings,
            )

    def solve(
        self, mode: str, q: np.ndarray, b_hard: np.ndarray, b_soft: np.ndarray | None = None
    ) -> QpResult:
        """Solve with the linear term q (n,) and right-hand sides; never raises on a solver failure."""
        qq = self._q
        qq[: self.n] = q
        bb = self._b
        bb[: self.m_hard] = b_hard
        if self.soft:
            if b_soft is None:
                raise ValueError("b_soft is required: this QP has soft output constraints")
            bb[self.m_hard : self.m_hard + self.m_soft] = b_soft
            bb[-1] = 0.0
        if self.backend == "daqp":
            return self._solve_daqp(mode, qq, bb)
        solver = self._solvers[mode]
        solver.update(q=qq, b=bb)
        sol = solver.solve()
        x = np.asarray(sol.x, dtype=float)
        ok = sol.status in _OK and bool(np.all(np.isfinite(x)))
        slack = float(x[self.n]) if self.soft and ok else 0.0
        return QpResult(
            x=x[: self.n].copy(),
            slack=slack,
            z=np.asarray(sol.z, dtype=float),
            status=str(sol.status).rsplit(".", 1)[-1],
            ok=ok,
            solve_s=float(sol.solve_time),
        )

    def _solve_daqp(self, mode: str, q: np.ndarray, b: np.ndarray) -> QpResult:
        t0 = time.perf_counter()
        # daqp reads |b| >= 1e30 as "no bound" and a non-finite entry poisons its workspace for the
        # next solves: such data (absurd inputs) never reach it
        q_abs = float(np.abs(q).max()) if q.size else 0.0  # one reduction each (NaN: not < BIG)
        b_abs = float(np.abs(b).max()) if b.size else 0.0
        if not (q_abs < _DAQP_BIG and b_abs < _DAQP_BIG):
            return self._failed("BadData", t0)
        m = self._models.get(mode)
        if m is None:
            m = daqp.Model()
            lower = np.full(b.shape, -1e30)  # one-sided rows (daqp's "no lower bound")
            flag, _ = m.setup(self._p[mode], q, self.a, b, lower, np.zeros(b.shape, dtype=np.intc))
            if flag < 0:  # e.g. a bound below -1e30 (absurd inputs): no model kept, the next step retries
                return self._failed(f"SetupFailed{int(flag)}", t0)
            self._models[mode] = m
        else:
            m.update(f=q, bupper=b)
        x_, _, flag, info = m.solve()
        x = np.asarray(x_, dtype=float)
        ok = flag in (1, 2) and bool(np.isfinite(x).all())
        if ok and b.size:  # the solution meets the rows it was given (daqp's primal tolerance is 1e-6)
            ok = max(float((self.a @ x - b).max()), 0.0) <= _FEAS_TOL * (1.0 + b_abs)
        if not ok:
            del self._models[mode]  # set up afresh next time: no state of a failed solve is kept
        slack = float(x[self.n]) if self.soft and ok else 0.0
        return QpResult(
            x=x[: self.n].copy(),
            slack=slack,
            z=np.asarray(info.get("lam", np.zeros(0)), dtype=float),
            status=_DAQP_STATUS.get(int(flag), f"Failed{int(flag)}"),
            ok=ok,
            solve_s=time.perf_counter() - t0,
        )

    def _failed(self, status: str, t0: float) -> QpResult:
        return QpResult(
            x=np.full(self.n, np.nan),
            slack=0.0,
            z=np.zeros(0),
            status=status,
            ok=False,
            solve_s=time.perf_counter() - t0,
        )
