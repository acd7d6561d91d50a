"""PID baseline on the supply-air temperature of the coupled plant (no decoupling).

Pure numpy/math, no I/O, no clock. Scalar signals are floats: ``y`` is the room temperature [°C],
``w`` the setpoint [°C], ``u`` the supply-air temperature [°C], ``t_out_c`` the outdoor temperature.

The controller is the ISA (standard) form with setpoint weight ``b`` on P and a filtered derivative
on the measurement only (no setpoint kick)::

    u = kp·[ (b·w − y) + (1/(ti·s))·(w − y) − (td·s / (1 + Tf·s))·y ] + u_ff,   Tf = td / N

discretised with backward Euler over ``dt_s = h`` and run in velocity (incremental) form,
``u(k) = sat(u(k−1) + Δu(k))`` with::

    ΔP(k)  = kp·(b·(w(k) − w(k−1)) − (y(k) − y(k−1)))
    ΔI(k)  = kp·h/ti·(w(k) − y(k))
    D(k)   = Tf/(Tf + h)·D(k−1) − kp·td/(Tf + h)·(y(k) − y(k−1)),   ΔD(k) = D(k) − D(k−1)
    Δu_ff  = k_ff·(t_out(k) − t_out(k−1))

**Anti-windup.** The velocity form has no integrator state: the integral *is* the stored output.
Because the stored ``u(k−1)`` is the saturated (and rate-limited) value actually applied, the
"integrator" can never run beyond the actuator limits; while saturated, each increment pushing further
out is discarded, and the first increment of the opposite sign (at the latest when the error changes
sign) moves the output off the limit at once. The cost: increments lost in saturation are not
replayed, so after saturation the P and D parts restart from the limit (like a conditional reset of
the integral) — harmless here because integral action removes any offset. A rate limit
``|Δu| ≤ du_max`` is applied to the increment before saturation, with the same effect.

**Feed-forward.** The static gain ``k_ff`` from the outdoor temperature enters as an increment, so
the absolute reference ``t_out_ref`` of ``u_ff = k_ff·(t_out − t_out_ref)`` drops out and the start is
bumpless; :func:`pid_feedforward_gain` gives the gain that cancels the facade loss at steady state.

**Tuning.** :func:`simc_tuning` (Skogestad 2003) from a first-order-plus-dead-time model, which
:func:`fopdt_from_discrete` derives from a discrete first-order model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "OptimumStart",
    "PidController",
    "PidTuning",
    "closed_loop_recovery_rate",
    "fopdt_from_discrete",
    "pid_feedforward_gain",
    "simc_tuning",
]


def _finite(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def _positive(value: float, name: str) -> float:
    value = _finite(value, name)
    if value <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return value


@dataclass(frozen=True, slots=True)
class PidTuning:
    """PID parameters (ISA form).

    Attributes
    ----------
    kp : float
        Proportional gain [K supply / K room], non-zero; positive for this plant (a warmer supply
        air warms the room).
    ti_s : float
        Integral time [s], > 0; ``math.inf`` disables integral action.
    td_s : float
        Derivative time [s], >= 0 (0: PI).
    n_filter : float
        Derivative filter ratio N, > 0: the derivative is filtered with ``Tf = td_s / n_filter``.
    b_sp : float
        Setpoint weight on the proportional part, in [0, 1].
    """

    kp: float
    ti_s: float
    td_s: float = 0.0
    n_filter: float = 10.0
    b_sp: float = 1.0

    def __post_init__(self) -> None:
        if _finite(self.kp, "kp") == 0:
            raise ValueError("kp must be non-zero")
        if math.isnan(self.ti_s) or self.ti_s <= 0:
            raise ValueError(f"ti_s must be > 0 (inf disables integral action), got {self.ti_s!r}")
        if _finite(self.td_s, "td_s") < 0:
            raise ValueError(f"td_s must be >= 0, got {self.td_s!r}")
        _positive(self.n_filter, "n_filter")
        if not 0.0 <= _finite(self.b_sp, "b_sp") <= 1.0:
            raise ValueError(f"b_sp must lie in [0, 1], got {self.b_sp!r}")


def simc_tuning(k_gain: float, tau_s: float, theta_s: float, tau_c_s: float | None = None) -> PidTuning:
    """SIMC PI tuning (Skogestad 2003) of a first-order-plus-dead-time model ``K e^(−θs)/(τs + 1)``.

    ``kp = τ / (K (τc + θ))``, ``ti = min(τ, 4 (τc + θ))``, ``td = 0`` (first-order model: PI).

    Choice of ``τc`` (the desired closed-loop time constant) when ``tau_c_s`` is ``None``:
    ``τc = max(θ, τ/2)``. Skogestad's "tight control" choice ``τc = θ`` is kept for delay-dominant
    models (θ ≥ τ/2). For the lag-dominant room models here θ is only the ZOH half sample (see
    :func:`fopdt_from_discrete`), and ``τc = θ`` would ask for a loop nearly ``2τ/h`` times faster than
    the plant — close to dead-beat (for the paper's plant, a = 0.7476, b = 0.2524, h = 500 s: an
    oscillating closed-loop pole at z ≈ −0.15 and a gain margin of 4.9 dB) and fragile against the
    coupling and facade terms the PID does not model. ``τc = τ/2`` (closed loop twice as fast as open
    loop; there poles ≈ 0.45 and 0.79, gain margin 11.8 dB) is the practitioner's setting used instead.

    Parameters
    ----------
    k_gain : float
        Static gain K, non-zero.
    tau_s : float
        Time constant τ [s], > 0.
    theta_s : float
        Dead time θ [s], >= 0.
    tau_c_s : float or None
        Desired closed-loop time constant τc [s], >= 0 with τc + θ > 0; ``None``: ``max(θ, τ/2)``.

    Returns
    -------
    PidTuning
        ``kp``, ``ti_s``, ``td_s = 0``.

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    """
    k_gain = _finite(k_gain, "k_gain")
    if k_gain == 0:
        raise ValueError("k_gain must be non-zero")
    tau_s = _positive(tau_s, "tau_s")
    theta_s = _finite(theta_s, "theta_s")
    if theta_s < 0:
        raise ValueError(f"theta_s must be >= 0, got {theta_s!r}")
    if tau_c_s is None:
        tau_c_s = max(theta_s, tau_s / 2.0)
    tau_c_s = _finite(tau_c_s, "tau_c_s")
    if tau_c_s < 0 or tau_c_s + theta_s <= 0:
        raise ValueError(f"tau_c_s must be >= 0 with tau_c_s + theta_s > 0, got {tau_c_s!r}")
    kp = tau_s / (k_gain * (tau_c_s + theta_s))
    ti_s = min(tau_s, 4.0 * (tau_c_s + theta_s))
    return PidTuning(kp=kp, ti_s=ti_s, td_s=0.0)


def fopdt_from_discrete(
    a_pole: float, b_gain: float, dt_s: float, delay_steps: int = 0
) -> tuple[float, float, float]:
    """First-order-plus-dead-time ``(K, τ, θ)`` of ``y(k+1) = a y(k) + b u(k − delay_steps)``.

    ``τ = −dt/ln(a)`` (the ZOH pole ``a = e^(−dt/τ)``), ``K = b/(1 − a)`` (static gain), and
    ``θ = (delay_steps + 1/2)·dt``: a sampler with zero-order hold delays the signal by half a sample
    on average (its phase lag at low frequency is ``ω·dt/2``), the usual approximation for tuning
    continuous-time rules on a sampled loop (Åström & Wittenmark).

    Parameters
    ----------
    a_pole : float
        Discrete pole, in (0, 1) (stable, non-oscillating).
    b_gain : float
        Input coefficient, non-zero.
    dt_s : float
        Sample time [s], > 0.
    delay_steps : int
        Extra whole-sample input delay, >= 0.

    Returns
    -------
    (k_gain, tau_s, theta_s) : tuple of float

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    """
    a_pole = _finite(a_pole, "a_pole")
    if not 0.0 < a_pole < 1.0:
        raise ValueError(f"a_pole must lie in (0, 1), got {a_pole!r}")
    b_gain = _finite(b_gain, "b_gain")
    if b_gain == 0:
        raise ValueError("b_gain must be non-zero")
    dt_s = _positive(dt_s, "dt_s")
    if isinstance(delay_steps, bool) or not isinstance(delay_steps, int | np.integer) or delay_steps < 0:
        raise ValueError(f"delay_steps must be an int >= 0, got {delay_steps!r}")
    return b_gain / (1.0 - a_pole), -dt_s / math.log(a_pole), (int(delay_steps) + 0.5) * dt_s


def pid_feedforward_gain(
    ua_facade_w_per_k: float, rho_kg_per_m3: float, cp_j_per_kgk: float, airflow_m3_per_h: float
) -> float:
    """Static feed-forward gain ``k_ff`` [K supply / K outdoor] that cancels the facade loss.

    At steady state with the room held at ``T``, the supply air must balance the facade::

        0 = ρ c_p Q (Tu − T) + UA (T0 − T)   ⇒   Tu = T + UA (T − T0) / (ρ c_p Q)
        ⇒  ∂Tu/∂T0 = −UA / (ρ c_p Q)

    so the value returned is ``k_ff = −UA/(ρ c_p Q)`` (negative: a colder outside needs warmer supply
    air), ready to pass as ``PidController(..., k_ff=...)``. ``Q`` is in m³/s (``airflow_m3_per_h/3600``).
    For the paper's outer office (UA 3.34 W/K, ρ c_p Q 33.5 W/K) this is ≈ −0.0997.

    Parameters
    ----------
    ua_facade_w_per_k : float
        Facade conductance U·A [W/K], >= 0.
    rho_kg_per_m3, cp_j_per_kgk : float
        Air density and specific heat, > 0.
    airflow_m3_per_h : float
        Supply-air flow, > 0.

    Returns
    -------
    float
        ``k_ff`` (<= 0).

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    """
    ua = _finite(ua_facade_w_per_k, "ua_facade_w_per_k")
    if ua < 0:
        raise ValueError(f"ua_facade_w_per_k must be >= 0, got {ua!r}")
    g_flow_w_per_k = (
        _positive(rho_kg_per_m3, "rho_kg_per_m3")
        * _positive(cp_j_per_kgk, "cp_j_per_kgk")
        * _positive(airflow_m3_per_h, "airflow_m3_per_h")
        / 3600.0
    )
    return -ua / g_flow_w_per_k


class PidController:
    """Velocity-form PID with anti-windup, rate limit and outdoor feed-forward (see module docstring).

    Parameters
    ----------
    tuning : PidTuning
        Gains.
    dt_s : float
        Sample time h [s], > 0.
    u_min, u_max : float
        Saturation of the supply-air temperature [°C], ``u_min < u_max``.
    du_max : float or None
        Rate limit ``|Δu| ≤ du_max`` per step [K], > 0; ``None``: none.
    k_ff : float
        Static feed-forward gain from the outdoor temperature (see :func:`pid_feedforward_gain`).
    u_init : float or None
        Output assumed at ``k = −1`` when :meth:`step` is called before :meth:`reset`, in
        ``[u_min, u_max]``; ``None``: the first setpoint clipped to the limits (neutral supply air).

    Raises
    ------
    ValueError
        On a bad argument, naming it.
    """

    def __init__(
        self,
        tuning: PidTuning,
        dt_s: float,
        *,
        u_min: float = 15.0,
        u_max: float = 35.0,
        du_max: float | None = None,
        k_ff: float = 0.0,
        u_init: float | None = None,
    ) -> None:
        if not isinstance(tuning, PidTuning):
            raise ValueError(f"tuning must be a PidTuning, got {type(tuning).__name__}")
        self._tuning = tuning
        self._dt_s = _positive(dt_s, "dt_s")
        self._u_min = _finite(u_min, "u_min")
        self._u_max = _finite(u_max, "u_max")
        if not self._u_min < self._u_max:
            raise ValueError(f"need u_min < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        self._du_max = None if du_max is None else _positive(du_max, "du_max")
        self._k_ff = _finite(k_ff, "k_ff")
        if u_init is not None and not self._u_min <= _finite(u_init, "u_init") <= self._u_max:
            raise ValueError(f"u_init must lie in [u_min, u_max] = [{u_min}, {u_max}], got {u_init!r}")
        self._u_init = None if u_init is None else float(u_init)
        tf_s = tuning.td_s / tuning.n_filter
        self._d_pole = tf_s / (tf_s + self._dt_s)  # Tf/(Tf + h), 0 when td = 0
        self._d_gain = tuning.kp * tuning.td_s / (tf_s + self._dt_s)  # kp td/(Tf + h)
        self._i_gain = tuning.kp * self._dt_s / tuning.ti_s  # 0 when ti = inf
        self._started = False
        self._u_prev = 0.0
        self._y_prev = 0.0
        self._w_prev = 0.0
        self._d_prev = 0.0
        self._t_out_prev: float | None = None

    @property
    def tuning(self) -> PidTuning:
        """The gains."""
        return self._tuning

    @property
    def u(self) -> float | None:
        """Last output applied (saturated) [°C], ``None`` before the first :meth:`reset`/:meth:`step`."""
        return self._u_prev if self._started else None

    def reset(self, y: float, w: float, u: float, t_out_c: float | None = None) -> None:
        """Bumpless (re)start: the next :meth:`step` with the same ``y``, ``w``, ``t_out_c`` changes ``u``
        by the integral increment only.

        Parameters
        ----------
        y : float
            Current room temperature [°C].
        w : float
            Current setpoint [°C].
        u : float
            Output currently applied [°C]; clipped to ``[u_min, u_max]``.
        t_out_c : float or None
            Current outdoor temperature, the feed-forward's reference.

        Raises
        ------
        ValueError
            On a non-finite argument, naming it.
        """
        self._y_prev = _finite(y, "y")
        self._w_prev = _finite(w, "w")
        self._u_prev = min(max(_finite(u, "u"), self._u_min), self._u_max)
        self._t_out_prev = None if t_out_c is None else _finite(t_out_c, "t_out_c")
        self._d_prev = 0.0
        self._started = True

    def step(
        self,
        y: float,
        w: float,
        t_out_c: float | None = None,
        *,
        u_lo: float | None = None,
        u_hi: float | None = None,
    ) -> float:
        """One control step.

        Parameters
        ----------
        y : float
            Room temperature at ``t_k`` [°C].
        w : float
            Setpoint at ``t_k`` [°C].
        t_out_c : float or None
            Outdoor temperature at ``t_k`` (held over the step); ``None``: no feed-forward increment
            this step (the last known value is kept as reference).
        u_lo, u_hi : float or None
            Tighter limits of this step only (the air handler's mode: heating only ``u_lo = y``),
            within ``[u_min, u_max]``; the output is clamped to them (velocity form: no wind-up).

        Returns
        -------
        float
            Supply-air temperature ``u(k)`` [°C], in ``[u_min, u_max]`` (and ``[u_lo, u_hi]``), to hold
            over ``[t_k, t_k+1)``.

        Raises
        ------
        ValueError
            On a non-finite argument, naming it.
        """
        y = _finite(y, "y")
        w = _finite(w, "w")
        t_out = None if t_out_c is None else _finite(t_out_c, "t_out_c")
        if not self._started:
            u0 = self._u_init if self._u_init is not None else w
            self.reset(y, w, u0, t_out)
        tn = self._tuning
        dy = y - self._y_prev
        du_p = tn.kp * (tn.b_sp * (w - self._w_prev) - dy)
        du_i = self._i_gain * (w - y)
        d_now = self._d_pole * self._d_prev - self._d_gain * dy
        du_d = d_now - self._d_prev
        du_ff = 0.0
        if t_out is not None:
            if self._t_out_prev is not None:
                du_ff = self._k_ff * (t_out - self._t_out_prev)
            self._t_out_prev = t_out
        du = du_p + du_i + du_d + du_ff
        if self._du_max is not None:
            du = min(max(du, -self._du_max), self._du_max)
        lo = self._u_min if u_lo is None else min(max(u_lo, self._u_min), self._u_max)
        hi = self._u_max if u_hi is None else max(min(u_hi, self._u_max), lo)
        u = min(max(self._u_prev + du, lo), hi)
        self._u_prev, self._y_prev, self._w_prev, self._d_prev = u, y, w, d_now
        return u


class OptimumStart:
    """Optimum start of a building automation system: the setpoint rise of a schedule begins early, by a
    lead time learned per zone from the recovery rate the zone actually showed.

    Per step, with the room temperature ``T`` and the scheduled setpoints ahead, the first scheduled
    rise ``w(k+j) > w(k)`` within ``max_lead_s`` is taken early when

        j·dt_s <= lead = (w(k+j) − band_k − T) / rate

    (``rate`` in K/s): from then on the controller follows ``w(k+j)`` (the recovery). When the room
    first comes within ``band_k`` of the target, the recovery observed, ``(T − T_start) / (t − t_start)``,
    updates the rate by exponential averaging, ``rate ← (1 − α)·rate + α·observed`` — the adaptive
    optimum start of building automation (the lead scales with the temperature still to recover). The
    raised setpoint is held until the schedule reaches it. A recovery that has not arrived when the
    schedule reaches the target goes on being timed (the schedule's setpoint is the same) up to
    ``2·max_lead_s``, then is scored as it stands, so a rate guessed too high is corrected too.

    Pure: floats in, floats out; no clock.

    Parameters
    ----------
    dt_s : float
        Control step [s], > 0.
    rate_k_per_s : float
        Initial recovery rate [K/s], > 0 (see :func:`closed_loop_recovery_rate`).
    max_lead_s : float
        Longest lead time [s] (how far ahead the schedule is read), > 0.
    band_k : float
        Arrival band [K], >= 0: a recovery has arrived at ``T >= target − band_k``.
    alpha : float
        Learning weight α in (0, 1].
    """

    def __init__(
        self, dt_s: float, rate_k_per_s: float, *, max_lead_s: float = 4 * 3600.0, band_k: float = 0.1,
        alpha: float = 0.5,
    ) -> None:  # fmt: skip
        self.dt_s = _positive(dt_s, "dt_s")
        self.rate_k_per_s = _positive(rate_k_per_s, "rate_k_per_s")
        self.max_lead_s = _positive(max_lead_s, "max_lead_s")
        self.band_k = _finite(band_k, "band_k")
        if self.band_k < 0:
            raise ValueError(f"band_k must be >= 0, got {band_k!r}")
        self.alpha = _finite(alpha, "alpha")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
        self.n_look = max(1, math.ceil(self.max_lead_s / self.dt_s))
        self.target_c: float | None = None  # the setpoint of the recovery under way
        self._due = 0  # steps until the schedule itself reaches the target
        self._k0 = 0
        self._t0_c = 0.0
        self._k = 0
        self._learning = False
        self._goal_c = 0.0
        self.learned: list[float] = []  # the rates observed, in order [K/s]

    @property
    def active(self) -> bool:
        """The setpoint is raised early (until the schedule itself reaches the target)."""
        return self.target_c is not None

    def setpoint(self, t_room_c: float, w_ahead_c: np.ndarray) -> float:
        """The setpoint to follow now.

        Parameters
        ----------
        t_room_c : float
            Room temperature now [°C].
        w_ahead_c : (>= 1 + n_look,) ndarray
            Scheduled setpoint w(k), w(k+1), …, w(k+n_look).

        Returns
        -------
        float
            ``w(k)``, or the target of the recovery under way.
        """
        y = _finite(t_room_c, "t_room_c")
        w = np.asarray(w_ahead_c, dtype=float)
        w_now = float(w[0])
        self._k += 1
        if self._learning:  # time the recovery begun early until it arrives (or gives up)
            elapsed_s = (self._k - self._k0) * self.dt_s
            if w_now < self._goal_c and (self.target_c is None):
                self._learning = False  # the schedule fell back before arrival: not scored
            elif y >= self._goal_c - self.band_k or elapsed_s >= 2.0 * self.max_lead_s:
                if y > self._t0_c:
                    obs = (y - self._t0_c) / elapsed_s
                    self.learned.append(obs)
                    self.rate_k_per_s = (1.0 - self.alpha) * self.rate_k_per_s + self.alpha * obs
                self._learning = False
        if self.target_c is not None:
            self._due -= 1
            if self._due > 0 and w_now < self.target_c:
                return self.target_c  # held until the schedule itself reaches the target
            self.target_c = None
        n = min(self.n_look, w.size - 1)
        rises = np.flatnonzero(w[1 : n + 1] > w_now + 1e-9)
        if rises.size == 0:
            return w_now
        j = int(rises[0]) + 1
        target = float(w[j])
        lead_s = max(target - self.band_k - y, 0.0) / self.rate_k_per_s
        if j * self.dt_s > lead_s:
            return w_now
        self.target_c, self._due, self._k0, self._t0_c = target, j, self._k, y
        self._learning, self._goal_c = True, target
        return target


def closed_loop_recovery_rate(
    tuning: PidTuning, a_pole: float, b_gain: float, dt_s: float, *, step_k: float = 3.0, band_k: float = 0.1
) -> float:
    """The recovery rate [K/s] the PID gives on its own first-order model ``y+ = a y + b u`` (deviation
    form, no limits) for a setpoint step of ``step_k``: ``(step_k − band_k) / t_arrive``, ``t_arrive``
    the first sample within ``band_k`` of the step. The optimum start's initial guess, before any
    recovery has been observed."""
    if not step_k > band_k >= 0:
        raise ValueError(f"need step_k > band_k >= 0, got step_k={step_k!r}, band_k={band_k!r}")
    pid = PidController(tuning, dt_s, u_min=-1e9, u_max=1e9, u_init=0.0)
    pid.reset(0.0, 0.0, 0.0)
    y = 0.0
    for k in range(1, 10_000):
        u = pid.step(y, step_k)
        y = a_pole * y + b_gain * u
        if y >= step_k - band_k:
            return (step_k - band_k) / (k * dt_s)
    raise ValueError("the closed loop does not reach the step (unstable or too slow a tuning)")
