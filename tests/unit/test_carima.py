"""The Diophantine prediction matrices equal a brute-force step-by-step simulation of the CARIMA model.

Property: for any past (y, Δu, Δv) and any future (Δu, Δv), G Δu_f + V Δv_f + S y_p + H Δu_p + W Δv_p
equals the output of iterating Ã(q⁻¹) y(k) = B Δu(k−1−nk) + D Δv(k−1−nkv) forward, to 1e-10.
"""

from __future__ import annotations

import numpy as np
import pytest

from zone_controller.carima import Carima, prediction_matrices

PAPER = Carima.first_order(0.7476, 0.2524, 0.02384)
SECOND_ORDER_DELAY = Carima(
    a=np.array([1.0, -1.5, 0.56]), b=np.array([0.3, 0.12]), d=np.array([0.05, -0.02, 0.01]), nk=2, nkv=1
)


def brute_force(
    m: Carima,
    y_past: np.ndarray,
    du_past: np.ndarray,
    dv_past: np.ndarray,
    du_fut: np.ndarray,
    dv_fut: np.ndarray,
    n_pred: int,
) -> np.ndarray:
    """Iterate the incremental difference equation; arrays are in time order, oldest first.

    y_past ends with y(k); du_past ends with Δu(k−1); du_fut starts with Δu(k); likewise for Δv.
    """
    a_t = np.convolve(m.a, [1.0, -1.0])
    y = {k: val for k, val in zip(range(1 - len(y_past), 1), y_past, strict=True)}
    du = {k: val for k, val in zip(range(-len(du_past), 0), du_past, strict=True)}
    dv = {k: val for k, val in zip(range(-len(dv_past), 0), dv_past, strict=True)}
    du.update({k: val for k, val in enumerate(du_fut)})
    dv.update({k: val for k, val in enumerate(dv_fut)})
    out = []
    for k in range(1, n_pred + 1):
        acc = -sum(a_t[i] * y[k - i] for i in range(1, a_t.size))
        acc += sum(m.b[i] * du.get(k - 1 - m.nk - i, 0.0) for i in range(m.b.size))
        acc += sum(m.d[i] * dv.get(k - 1 - m.nkv - i, 0.0) for i in range(m.d.size))
        y[k] = acc
        out.append(acc)
    return np.array(out)


@pytest.mark.parametrize("model", [PAPER, SECOND_ORDER_DELAY], ids=["paper-eq9-10", "2nd-order-delay"])
@pytest.mark.parametrize("part", ["free", "forced", "disturbance", "all"])
@pytest.mark.parametrize(("n_pred", "n_ctrl"), [(20, 20), (12, 4)])
def test_prediction_matches_brute_force(model: Carima, part: str, n_pred: int, n_ctrl: int) -> None:
    rng = np.random.default_rng(7)
    p = prediction_matrices(model, n_pred, n_ctrl)
    n_up, n_vp = model.nb + model.nk, model.nd + model.nkv
    y_past = rng.normal(20.0, 2.0, model.na + 1)
    du_past = rng.normal(0.0, 1.0, n_up)
    dv_past = rng.normal(0.0, 1.0, n_vp)
    du_fut = rng.normal(0.0, 1.0, n_ctrl)
    dv_fut = rng.normal(0.0, 1.0, n_pred)
    if part == "free":
        du_fut[:] = 0.0
        dv_fut[:] = 0.0
    elif part == "forced":
        y_past[:] = 0.0
        du_past[:] = 0.0
        dv_past[:] = 0.0
        dv_fut[:] = 0.0
    elif part == "disturbance":
        y_past[:] = 0.0
        du_past[:] = 0.0
        du_fut[:] = 0.0
    # the predictor wants newest-first past vectors
    y_hat = p.g @ du_fut + p.v @ dv_fut + p.s @ y_past[::-1] + p.h @ du_past[::-1] + p.w @ dv_past[::-1]
    ref = brute_force(model, y_past, du_past, dv_past, du_fut, dv_fut, n_pred)
    assert np.max(np.abs(y_hat - ref)) < 1e-10
    # the check is not vacuous: the predicted trajectory moves
    assert np.max(np.abs(ref)) > 1e-3


def test_step_response_of_paper_model_is_closed_form() -> None:
    """G's first column is the step response g_j = b (1 − a^j)/(1 − a) of eq. 9."""
    p = prediction_matrices(PAPER, 20, 20)
    j = np.arange(1, 21)
    assert np.allclose(p.g[:, 0], 0.2524 * (1 - 0.7476**j) / (1 - 0.7476), atol=1e-12)
    # Toeplitz, lower triangular
    assert np.allclose(np.triu(p.g, 1), 0.0)
    assert np.allclose(p.g[1:, 1:], p.g[:-1, :-1])


def test_bad_models_are_rejected() -> None:
    with pytest.raises(ValueError, match="monic"):
        Carima(a=np.array([2.0, -1.0]), b=np.array([1.0]))
    with pytest.raises(ValueError, match="n_ctrl"):
        prediction_matrices(PAPER, 5, 6)
    with pytest.raises(ValueError, match="delays"):
        Carima(a=np.array([1.0]), b=np.array([1.0]), nk=-1)
