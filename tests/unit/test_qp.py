"""The zones' QP solver on the edge cases a fuzzed or absurd input brings: data daqp would misread
(|b| >= 1e30 is its "no bound", NaN poisons its workspace) is refused without touching the solver, an
infeasible QP is reported as such, and the next ordinary QP is solved exactly again (closed form of a
box-constrained separable QP)."""

from __future__ import annotations

import numpy as np
import pytest

from zone_controller.qp import QpSolver

H = {"normal": 2.0 * np.eye(3)}
A = np.vstack([np.eye(3), -np.eye(3)])  # -1 <= x <= 1 with b = 1


def _exact(q: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min x'x + q'x over lo <= x <= hi: the unconstrained -q/2 clipped (separable)."""
    hi, lo = b[:3], -b[3:]
    return np.clip(-q / 2.0, lo, hi)


@pytest.mark.parametrize("backend", ["daqp", "clarabel"])
def test_absurd_data_never_poisons_the_next_solve(backend: str) -> None:
    qp = QpSolver(H, A, np.zeros((0, 3)), backend=backend)
    q, good = np.array([-4.0, 1.0, 0.5]), np.ones(6)
    bad = [
        np.r_[-1e308, good[1:]],
        np.r_[np.nan, good[1:]],
        np.r_[good[:5], np.inf],
        np.r_[-5.0, good[1:]],  # x0 <= -5 and x0 >= -1: infeasible
    ]
    for b in [good, *bad]:
        res = qp.solve("normal", q, b)
        if b is good:
            assert res.ok
            np.testing.assert_allclose(res.x, _exact(q, b), atol=1e-6)
        else:
            assert not res.ok, (backend, b, res)
        after = qp.solve("normal", q, good)
        assert after.ok, (backend, b, after.status)
        np.testing.assert_allclose(after.x, _exact(q, good), atol=1e-6)
    for q_bad in (np.array([np.nan, 0.0, 0.0]), np.array([1e300, 0.0, 0.0])):
        assert not qp.solve("normal", q_bad, good).ok
        assert qp.solve("normal", q, good).ok


def test_daqp_matches_the_closed_form_on_random_boxes() -> None:
    rng = np.random.default_rng(7)
    qp = QpSolver(H, A, np.zeros((0, 3)))
    for _ in range(200):
        q = rng.normal(0.0, 3.0, 3)
        b = rng.uniform(0.1, 2.0, 6)
        res = qp.solve("normal", q, b)
        assert res.ok
        assert res.status == "Solved"
        np.testing.assert_allclose(res.x, _exact(q, b), atol=1e-9)
