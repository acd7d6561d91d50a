"""The GPC's QP path (eq. 16–17) solved by daqp (the zones' solver), clarabel (their solver before) and
quadprog, on the same QPs: the ones the zones of a building really solve.

Records every QP of ``zonempc simulate SCENARIO`` (default ``campus-100``: 100 offices, occupancy by
floor, the supply limits active when occupancy starts and ends), then replays them, paired and in
turns, through:

* ``daqp``: ``zone_controller.qp.QpSolver(backend="daqp")``, what the zones use: a dual active-set
  solver, one ``daqp.Model`` per zone and mode, ``update(f, bupper)`` then ``solve`` per step;
* ``clarabel``: ``QpSolver(backend="clarabel")``, the zones' solver before: interior point, one solver
  per zone and mode built once, ``update(q, b)`` per step, presolve off;
* ``quadprog``: Goldfarb–Idnani, dense, one call per QP (no reuse API): an exact reference.

All solve the same standard form ``min ½zᵀPz + qᵀz s.t. A z ≤ b`` (z = moves and, with soft output
limits, the slack). Printed: per solver the median / p90 time of one solve as the zone would call it
(data update, solve, reading the solution) [µs], the agreement with clarabel (max |Δz| and the
largest relative difference of the optimal cost) and the worst constraint violation. quadprog is not
a dependency of zonempc (``pip install quadprog``); without it its column is left out.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

from building.scenario import load_scenario
from orchestrator.simulate import simulate
from zone_controller import qp as qp_mod


class _Recorded:
    """One QpSolver's data (its P per mode, A) and the (mode, q, b) of every solve it did."""

    def __init__(self, solver: qp_mod.QpSolver, hessians: dict[str, np.ndarray]) -> None:
        self.solver = solver
        self.p = {}
        for mode, h in hessians.items():
            p = np.zeros((solver.nz, solver.nz))
            p[: solver.n, : solver.n] = h
            if solver.soft:
                p[solver.n, solver.n] = 2.0 * solver.rho2
            self.p[mode] = p
        self.hessians = {m: np.array(h) for m, h in hessians.items()}
        self.solves: list[tuple[str, np.ndarray, np.ndarray]] = []


def record(scenario: str) -> tuple[list[_Recorded], int]:
    """Run ``simulate(scenario)`` with every QpSolver recorded; return them and the zone-steps."""
    recorded: list[_Recorded] = []
    init, solve = qp_mod.QpSolver.__init__, qp_mod.QpSolver.solve

    def init_rec(self: qp_mod.QpSolver, hessians: dict[str, np.ndarray], *a: Any, **kw: Any) -> None:
        init(self, hessians, *a, **kw)
        self._rec = _Recorded(self, hessians)  # type: ignore[attr-defined]
        recorded.append(self._rec)  # type: ignore[attr-defined]

    def solve_rec(
        self: qp_mod.QpSolver, mode: str, q: np.ndarray, b_hard: np.ndarray, b_soft: Any = None
    ) -> Any:
        out = solve(self, mode, q, b_hard, b_soft)
        self._rec.solves.append((mode, self._q.copy(), self._b.copy()))  # type: ignore[attr-defined]
        return out

    qp_mod.QpSolver.__init__ = init_rec  # type: ignore[method-assign]
    qp_mod.QpSolver.solve = solve_rec  # type: ignore[method-assign]
    try:
        scn = load_scenario(scenario)
        res = simulate(scn)
    finally:
        qp_mod.QpSolver.__init__ = init  # type: ignore[method-assign]
        qp_mod.QpSolver.solve = solve  # type: ignore[method-assign]
    return recorded, res.recorder.n_done * len(scn.zones)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default="campus-100")
    ap.add_argument("--max-qps", type=int, default=3000, help="replay at most this many QPs (default 3000)")
    args = ap.parse_args()
    try:
        import quadprog
    except ImportError:
        quadprog = None
        print("quadprog not installed: its column is left out (pip install quadprog)")

    t0 = time.perf_counter()
    recorded, zone_steps = record(args.scenario)
    n_qp = sum(len(r.solves) for r in recorded)
    print(
        f"scenario {args.scenario}: {zone_steps} zone-steps, {n_qp} QPs ({100 * n_qp / zone_steps:.0f} %)"
        f" recorded in {time.perf_counter() - t0:.1f} s"
    )
    jobs = [(r, s) for r in recorded for s in r.solves][: args.max_qps]
    sizes = sorted({(r.solver.nz, r.solver.a.shape[0]) for r, _ in jobs})
    print(f"replaying {len(jobs)} QPs; (variables, inequality rows): {sizes}")

    # one solver object per recorded QpSolver and mode, as the zones hold them
    a_hard = {id(r): r.solver.a[: r.solver.m_hard, : r.solver.n] for r in recorded}
    clar = {
        id(r): qp_mod.QpSolver(r.hessians, a_hard[id(r)], _soft_rows(r), backend="clarabel") for r in recorded
    }
    dq = {id(r): qp_mod.QpSolver(r.hessians, a_hard[id(r)], _soft_rows(r), backend="daqp") for r in recorded}
    times: dict[str, list[float]] = {"clarabel": [], "daqp": [], "quadprog": []}
    worst = {"daqp": [0.0, 0.0, 0.0], "quadprog": [0.0, 0.0, 0.0]}  # max |Δz|, rel Δcost, violation
    failed = {"clarabel": 0, "daqp": 0, "quadprog": 0}
    exact = 0.0  # max |z_daqp − z_quadprog|: the two active-set methods
    for r, (mode, q, b) in jobs:
        a, p = r.solver.a, r.p[mode]
        # clarabel, through the shipped class (its own update of q and b)
        s = clar[id(r)]
        n, mh = s.n, s.m_hard
        t = time.perf_counter()
        res = s.solve(mode, q[:n], b[:mh], b[mh : mh + s.m_soft] if s.soft else None)
        times["clarabel"].append(time.perf_counter() - t)
        if not res.ok:
            failed["clarabel"] += 1
            continue
        z_ref = np.concatenate([res.x, [res.slack]]) if s.soft else res.x
        cost_ref = 0.5 * z_ref @ p @ z_ref + q @ z_ref
        # daqp, through the shipped class
        d = dq[id(r)]
        t = time.perf_counter()
        res = d.solve(mode, q[:n], b[:mh], b[mh : mh + d.m_soft] if d.soft else None)
        times["daqp"].append(time.perf_counter() - t)
        z = np.concatenate([res.x, [res.slack]]) if d.soft else res.x
        _compare("daqp", z, res.ok, z_ref, cost_ref, p, q, a, b, worst, failed)
        z_daqp = z
        if quadprog is None:
            continue
        # quadprog: min ½zᵀGz − aᵀz s.t. Cᵀz ≥ b  ⇔  G = P, a = −q, C = −Aᵀ, b = −b
        t = time.perf_counter()
        try:
            z = quadprog.solve_qp(p, -q, -a.T, -b)[0]
            ok = True
        except ValueError:
            z, ok = np.full(q.shape, np.nan), False
        times["quadprog"].append(time.perf_counter() - t)
        _compare("quadprog", z, ok, z_ref, cost_ref, p, q, a, b, worst, failed)
        if ok and np.all(np.isfinite(z_daqp)):
            exact = max(exact, float(np.max(np.abs(z - z_daqp))))

    print(
        f"{'solver':10s} {'median us':>10s} {'p90 us':>8s} {'failed':>7s}"
        f" {'max|dz|':>9s} {'rel dcost':>10s} {'viol':>9s}"
    )
    for name, ts in times.items():
        if not ts:
            continue
        us = sorted(1e6 * x for x in ts)
        p90 = us[int(0.9 * (len(us) - 1))] if us else float("nan")
        w = worst.get(name, [0.0, 0.0, 0.0])
        print(
            f"{name:10s} {statistics.median(us) if us else float('nan'):10.1f} {p90:8.1f} {failed[name]:7d}"
            f" {w[0]:9.2e} {w[1]:10.2e} {w[2]:9.2e}"
        )
    if quadprog is not None:
        print(f"daqp vs quadprog: max |dz| {exact:.2e} (clarabel's |dz| is its interior-point tolerance)")
    med = {k: statistics.median(v) for k, v in times.items() if v}
    for name in ("daqp", "quadprog"):
        if name in med:
            print(f"clarabel / {name}: {med['clarabel'] / med[name]:.1f}x (median time per QP, same QPs)")


def _soft_rows(r: _Recorded) -> np.ndarray:
    s = r.solver
    return s.a[s.m_hard : s.m_hard + s.m_soft, : s.n] if s.soft else np.zeros((0, s.n))


def _compare(
    name: str,
    z: np.ndarray,
    ok: bool,
    z_ref: np.ndarray,
    cost_ref: float,
    p: np.ndarray,
    q: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    worst: dict[str, list[float]],
    failed: dict[str, int],
) -> None:
    if not ok or not np.all(np.isfinite(z)):
        failed[name] += 1
        return
    cost = 0.5 * z @ p @ z + q @ z
    w = worst[name]
    w[0] = max(w[0], float(np.max(np.abs(z - z_ref))))
    w[1] = max(w[1], abs(cost - cost_ref) / max(1.0, abs(cost_ref)))
    w[2] = max(w[2], float(np.max(a @ z - b, initial=0.0)))


if __name__ == "__main__":
    main()
