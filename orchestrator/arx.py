"""Least-squares ARX identification of zone models, and order selection by multi-step prediction error.

Pure numpy: arrays in, :class:`~building.scenario.zone_model.ZoneModel` out. The model structure of
order p (``zone_model`` module docstring, the ZOH convention of the plant and the controllers):

    y(k) = −Σ_{i=1..p} a_i y(k−i) + Σ_{i<p} b_i u(k−1−nk−i) + Σ_m Σ_{i<p} d_mi w_m(k−1−i)
           + Σ_j Σ_{i=0..p} c_ji y_j(k−i) + offset_c

y the room temperature, u the supply air, w_m the measured disturbances (outdoor, scheduled gains),
y_j the neighbours' temperatures (lag 0 included: inside a step the neighbour moves from y_j(k−1) to
y_j(k), and the exact sampled coupling weighs both). The parameters minimise the one-step error over
the usable rows of the training samples (all lags inside a run of valid samples, so gaps cut the data
into runs and no row straddles one). The columns are scaled to unit RMS and the normal equations
solved (Cholesky; a vanishing ridge for an order above what the data need).

The n-step prediction from a start s uses y measured up to s and the model's own outputs after it,
with u, w and the neighbours' y measured (a controller takes the neighbours' from their published
predictions); :func:`prediction_errors` gives the RMSE at horizon 1 and n over every start whose window
lies inside the evaluation samples.

Shapes: every signal is ``(n_samples,)``; masks are boolean ``(n_samples,)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from building.scenario.zone_model import DISTURBANCES, ZoneModel, model_from_arrays

__all__ = [
    "FitError",
    "OrderFit",
    "Selection",
    "ZoneData",
    "fit_arx",
    "predict",
    "prediction_errors",
    "select_order",
]

RANK_TOL_PIVOT = 1e-7  # smallest Cholesky pivot / largest of the scaled Gram matrix: below, a fit is refused
RIDGE = 1e-10  # relative ridge of an over-parameterised (non-strict) fit
MIN_ROWS_PER_PARAM = 3  # usable rows per parameter, at least


class FitError(ValueError):
    """The data cannot identify the model; the message is one line naming the column or the reason."""


@dataclass(frozen=True)
class ZoneData:
    """One zone's measured signals on a regular step grid (NaN-free where ``valid``).

    Attributes
    ----------
    zone : str
    dt_s : float
    y : (n,) room temperature [°C]
    u : (n,) supply-air temperature [°C]
    w : name → (n,) measured disturbances (names of ``zone_model.DISTURBANCES``)
    nb : neighbour → (n,) neighbours' room temperatures [°C]
    valid : (n,) bool, optional   samples usable (default: where every signal is finite)
    """

    zone: str
    dt_s: float
    y: np.ndarray
    u: np.ndarray
    w: Mapping[str, np.ndarray] = field(default_factory=dict)
    nb: Mapping[str, np.ndarray] = field(default_factory=dict)
    valid: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.y.shape[0])

    def mask(self) -> np.ndarray:
        """Valid samples: the given mask and every signal finite."""
        ok: np.ndarray = np.isfinite(self.y) & np.isfinite(self.u)
        for x in (*self.w.values(), *self.nb.values()):
            ok &= np.isfinite(x)
        if self.valid is not None:
            ok &= self.valid
        return ok

    def columns(self) -> list[tuple[str, np.ndarray]]:
        """Every signal with its name, for messages: y, u, the disturbances, the neighbours (named as
        the columns of a trend CSV: <zone>.t_room_c, <zone>.t_supply_c, t_out_c, <zone>.gains_w)."""
        cols = [(f"{self.zone}.t_room_c", self.y), (f"{self.zone}.t_supply_c", self.u)]
        cols += [(n if n == "t_out_c" else f"{self.zone}.{n}", x) for n, x in self.w.items()]
        cols += [(f"{z}.t_room_c", x) for z, x in self.nb.items()]
        return cols


def _lags(order: int, nk: int) -> int:
    """Samples back a row of order ``order`` reaches: y(k−p), u(k−p−nk), w(k−p), y_j(k−p)."""
    return order + nk


def usable_rows(ok: np.ndarray, lags: int) -> np.ndarray:
    """Rows k (indices) with samples k−lags … k all in ``ok`` (boolean (n,))."""
    n = ok.size
    if n <= lags:
        return np.zeros(0, dtype=int)
    bad = np.concatenate([[0], np.cumsum(~ok)])  # bad[k] = count of invalid samples before k
    k = np.arange(lags, n)
    out: np.ndarray = k[(bad[k + 1] - bad[k - lags]) == 0]
    return out


def _regressors(data: ZoneData, order: int, nk: int, rows: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Φ (n_rows, n_par) and the name of each column (messages and the parameter layout)."""
    cols: list[np.ndarray] = []
    names: list[str] = []
    for i in range(1, order + 1):
        cols.append(-data.y[rows - i])
        names.append(f"a{i}")
    for i in range(order):
        cols.append(data.u[rows - 1 - nk - i])
        names.append(f"b{i}")
    for name in DISTURBANCES:
        if name in data.w:
            for i in range(order):
                cols.append(data.w[name][rows - 1 - i])
                names.append(f"d.{name}.{i}")
    for z, x in data.nb.items():
        for i in range(order + 1):
            cols.append(x[rows - i])
            names.append(f"c.{z}.{i}")
    cols.append(np.ones(rows.size))
    names.append("offset")
    return np.column_stack(cols), names


def check_excitation(data: ZoneData, ok: np.ndarray) -> None:
    """Refuse signals that cannot be told apart from the offset: a constant column (FitError, one line)."""
    for name, x in data.columns():
        v = x[ok]
        if v.size and float(np.ptp(v)) <= 1e-9 * (1.0 + float(np.max(np.abs(v)))):
            raise FitError(
                f"column {name!r} is constant ({float(v[0]):g}) over the usable samples: it is not exciting"
                " and cannot be told from the offset (rank deficient)"
            )


def fit_arx(
    data: ZoneData, order: int, *, nk: int = 0, train: np.ndarray | None = None, strict: bool = True
) -> ZoneModel:
    """Least-squares ARX fit of order ``order`` (1 … 10) on the training samples (mask (n,), default all).

    ``strict``: refuse a rank-deficient regressor matrix (FitError naming the reason); otherwise the
    minimum-norm solution is taken (a higher order than the data need is over-parameterised).
    """
    if not 1 <= order <= 10:
        raise ValueError(f"order must be 1 … 10, got {order}")
    ok = data.mask() if train is None else data.mask() & train
    rows = usable_rows(ok, _lags(order, nk))
    n_par = 1 + order * (2 + len([n for n in DISTURBANCES if n in data.w])) + (order + 1) * len(data.nb)
    if rows.size < MIN_ROWS_PER_PARAM * n_par:
        raise FitError(
            f"zone {data.zone}: too few samples: {rows.size} usable rows (runs of {order + nk + 1} valid"
            f" consecutive samples) for {n_par} parameters of order {order}"
            f" (need {MIN_ROWS_PER_PARAM * n_par})"
        )
    phi, names = _regressors(data, order, nk, rows)
    target = data.y[rows]
    # normal equations of the columns scaled to unit RMS: a (n_par, n_par) Gram matrix is one BLAS
    # product, where an SVD or QR of the tall matrix costs ~100 times more on a loaded machine
    gram_raw = phi.T @ phi
    scale = np.sqrt(np.diag(gram_raw) / rows.size)
    scale[scale == 0.0] = 1.0
    gram = gram_raw / np.outer(scale, scale)
    rhs = (phi.T @ target) / scale
    if strict:
        try:
            piv = np.diag(np.linalg.cholesky(gram))
        except np.linalg.LinAlgError:
            piv = np.zeros(1)
        if piv.min() <= RANK_TOL_PIVOT * piv.max():
            check_excitation(data, ok)
            raise FitError(
                f"zone {data.zone}: the regressors of order {order} are collinear (a Cholesky pivot of"
                f" {piv.min() / max(piv.max(), 1e-300):.2g} of the largest):"
                " the inputs do not excite the model"
            )
        theta_s = np.linalg.solve(gram, rhs)
    else:  # possibly over-parameterised: a vanishing ridge picks one of the equivalent solutions
        ridge = RIDGE * float(np.trace(gram)) / gram.shape[0]
        theta_s = np.linalg.solve(gram + ridge * np.eye(gram.shape[0]), rhs)
    theta = theta_s / scale
    p = dict(zip(names, theta.tolist(), strict=True))
    a = np.array([1.0] + [p[f"a{i}"] for i in range(1, order + 1)])
    b = np.array([p[f"b{i}"] for i in range(order)])
    d = {n: np.array([p[f"d.{n}.{i}"] for i in range(order)]) for n in DISTURBANCES if n in data.w}
    coupling = {z: np.array([p[f"c.{z}.{i}"] for i in range(order + 1)]) for z in data.nb}
    return model_from_arrays(data.zone, data.dt_s, a, b, nk=nk, d=d, coupling=coupling, offset_c=p["offset"])


def _exogenous(model: ZoneModel, data: ZoneData) -> np.ndarray:
    """x(k) = B u + Σ D w + Σ C y_nb + offset for every k (n,), NaN where a lag leaves the data."""
    n = data.n
    out = np.full(n, model.offset_c)

    def add(coefs: Sequence[float], x: np.ndarray, lag0: int) -> None:
        for i, c in enumerate(coefs):
            lag = lag0 + i
            out[:lag] = np.nan
            out[lag:] += c * x[: n - lag]

    add(model.b, data.u, 1 + model.nk)
    for name, c in model.d:
        if name in data.w:
            add(c, data.w[name], 1)
    for z, c in model.coupling:
        add(c, data.nb[z], 0)
    return out


def predict(model: ZoneModel, data: ZoneData, starts: np.ndarray, n_steps: int) -> np.ndarray:
    """ŷ(s+1 … s+n_steps) (n_starts, n_steps) from each start s (y measured up to s, inputs measured)."""
    na = model.na
    a = np.array(model.a[1:])
    exo = _exogenous(model, data)
    buf = np.empty((starts.size, na + n_steps))
    for i in range(na):  # y(s−na+1 … s)
        buf[:, i] = data.y[starts - na + 1 + i]
    for j in range(1, n_steps + 1):
        col = na + j - 1
        acc = exo[starts + j].copy()
        for i in range(1, na + 1):
            acc -= a[i - 1] * buf[:, col - i]
        buf[:, col] = acc
    return buf[:, na:]


def prediction_errors(
    model: ZoneModel, data: ZoneData, n_steps: int, evaluate: np.ndarray | None = None
) -> tuple[float, float, np.ndarray]:
    """RMSE [K] of the 1-step and the ``n_steps``-step predictions over the evaluation samples
    (mask (n,), default all), and the starts used (every start whose lags and horizon are valid)."""
    ok = data.mask() if evaluate is None else data.mask() & evaluate
    lags = max(model.na, len(model.b) + model.nk, max((len(c) for _, c in model.d), default=0))
    lags = max(lags, max((len(c) - 1 for _, c in model.coupling), default=0))
    # a start s needs s−lags … s+n_steps valid: rows of usable_rows shifted back by n_steps
    ends = usable_rows(ok, lags + n_steps)
    starts = ends - n_steps
    if starts.size == 0:
        raise FitError(
            f"zone {data.zone}: no window of {lags + n_steps + 1} consecutive valid samples to evaluate"
            f" {n_steps}-step predictions"
        )
    pred = predict(model, data, starts, n_steps)
    err1 = pred[:, 0] - data.y[starts + 1]
    errn = pred[:, -1] - data.y[starts + n_steps]
    return float(np.sqrt(np.mean(err1**2))), float(np.sqrt(np.mean(errn**2))), starts


@dataclass(frozen=True)
class OrderFit:
    """One candidate order: its model and its validation errors [K]."""

    order: int
    model: ZoneModel
    rmse_1: float
    rmse_n: float


@dataclass(frozen=True)
class Selection:
    """The candidates of :func:`select_order` and the chosen one."""

    zone: str
    n_pred: int
    fits: tuple[OrderFit, ...]
    chosen: OrderFit


SELECT_REL = 0.1  # the smallest order within 10 % …
SELECT_ABS_K = 1e-3  # … plus 1 mK of the best n-step validation RMSE is chosen


def select_order(
    data: ZoneData,
    train: np.ndarray,
    validate: np.ndarray,
    *,
    n_pred: int,
    orders: Sequence[int] = (1, 2, 3),
    nk: int = 0,
) -> Selection:
    """Fit every order on ``train`` (mask (n,)), score its ``n_pred``-step prediction RMSE on ``validate``
    and choose the smallest order within SELECT_REL · best + SELECT_ABS_K of the best (parsimony).

    The lowest order must identify (a rank-deficient one is refused with FitError); higher ones may be
    over-parameterised (minimum-norm solution), and one whose model is unstable is skipped.
    """
    fits: list[OrderFit] = []
    for i, p in enumerate(sorted(orders)):
        m = fit_arx(data, p, nk=nk, train=train, strict=i == 0)
        if i > 0 and np.max(np.abs(m.poles()), initial=0.0) >= 1.0:
            continue
        r1, rn, _ = prediction_errors(m, data, n_pred, validate)
        fits.append(OrderFit(p, m, r1, rn))
    best = min(f.rmse_n for f in fits)
    chosen = next(f for f in fits if f.rmse_n <= (1.0 + SELECT_REL) * best + SELECT_ABS_K)
    return Selection(data.zone, n_pred, tuple(fits), chosen)
