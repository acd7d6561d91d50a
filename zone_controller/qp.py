"""The constrained GPC step as a QP solved with clarabel (paper eq. 16–17). The only clarabel import.

Standard form (clarabel): min ½ zᵀPz + qᵀz  s.t.  A z + s = b, s ≥ 0 (one nonnegative cone), i.e.
A z ≤ b row by row. The decision is z = [Δu_f (n_ctrl,), σ] with σ ≥ 0 the slack of the soft output
constraints (penalised by ρ₁σ + ρ₂σ²; absent when there are none).

The constraint matrix depends only on the zone's own model, so one solver per Hessian (normal and
eq. 11 disturbance mode) is built once with presolve off, and every step only ``update(q=…, b=…)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

__all__ = ["QpResult", "QpSolver"]

_OK = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}


@dataclass(frozen=True, slots=True)
class QpResult:
    """x (n,) the moves (without slack), z the clarabel duals (n_rows,), status name, solve time [s]."""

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
    """

    def __init__(
        self,
        hessians: dict[str, np.ndarray],
        a_hard: np.ndarray,
        a_soft: np.ndarray,
        slack_weight: tuple[float, float] = (1e5, 1e5),
    ) -> None:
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
        a_csc = sp.csc_matrix(a)
        for mode, h in hessians.items():
            p = np.zeros((nz, nz))
            p[:n, :n] = h
            if self.soft:
                p[n, n] = 2.0 * self.rho2
            p_csc = sp.triu(sp.csc_matrix(p)).tocsc()
            if self.soft:
                self._q[n] = self.rho1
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
