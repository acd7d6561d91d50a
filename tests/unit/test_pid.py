"""Tests of the PID baseline (zone_controller/pid.py): closed loops on discrete and RC plants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from zone_controller.pid import (
    PidController,
    PidTuning,
    fopdt_from_discrete,
    pid_feedforward_gain,
    simc_tuning,
)

# the paper's zone (design.md): B/A = 0.2524/(1 − 0.7476 z⁻¹), Ts = 500 s
A_POLE, B_GAIN, DT_S = 0.7476, 0.2524, 500.0
D_LOSS = -0.3  # constant disturbance per step [K], e.g. a net heat loss


def _paper_tuning() -> PidTuning:
    return simc_tuning(*fopdt_from_discrete(A_POLE, B_GAIN, DT_S))


def _run_discrete(ctrl, w: np.ndarray, y0: float, d: float = D_LOSS) -> tuple[np.ndarray, np.ndarray]:
    """Close the loop on y(k+1) = a y(k) + b u(k) + d; returns (y, u), both (n,)."""
    y = y0
    ys, us = [], []
    for wk in w:
        u = ctrl(y, float(wk))
        ys.append(y)
        us.append(u)
        y = A_POLE * y + B_GAIN * u + d
    return np.array(ys), np.array(us)


class _PositionalPi:
    """Textbook positional PI, u = sat(kp e + I), I += kp h/ti e — no anti-windup, on purpose."""

    def __init__(self, tuning: PidTuning, dt_s: float, i0: float) -> None:
        self.kp, self.ki, self.i = tuning.kp, tuning.kp * dt_s / tuning.ti_s, i0

    def __call__(self, y: float, w: float) -> float:
        e = w - y
        self.i += self.ki * e
        return float(np.clip(self.kp * e + self.i, 15.0, 35.0))


# ---------------------------------------------------------------------------------------------- tuning


def test_fopdt_from_discrete_paper_numbers() -> None:
    k, tau, theta = fopdt_from_discrete(A_POLE, B_GAIN, DT_S)
    # K = 0.2524/(1 − 0.7476) = 1; ln 0.7476 = ln 0.75 + ln 0.9968 = −0.287682 − 0.003205 = −0.290887
    # → τ = 500/0.290887 = 1718.88 s; θ = 500/2 = 250 s
    assert k == pytest.approx(1.0, rel=1e-12)
    assert tau == pytest.approx(1718.88, rel=1e-5)
    assert theta == 250.0
    assert fopdt_from_discrete(0.5, 1.0, 10.0, delay_steps=2)[2] == 25.0  # (2 + ½)·10
    # τ is the continuous pole whose ZOH image is a
    assert math.exp(-DT_S / tau) == pytest.approx(A_POLE, rel=1e-12)


def test_simc_numbers_by_hand() -> None:
    # K = 2, τ = 1000, θ = 100, default τc = max(θ, τ/2) = 500:
    # kp = 1000/(2·600) = 0.83333, ti = min(1000, 4·600 = 2400) = 1000
    t = simc_tuning(2.0, 1000.0, 100.0)
    assert t.kp == pytest.approx(0.833333, rel=1e-5)
    assert t.ti_s == pytest.approx(1000.0)
    assert t.td_s == 0.0
    # tight τc = θ = 100: kp = 1000/(2·200) = 2.5, ti = min(1000, 800) = 800
    t = simc_tuning(2.0, 1000.0, 100.0, tau_c_s=100.0)
    assert (t.kp, t.ti_s) == pytest.approx((2.5, 800.0))
    # delay-dominant K = 1, τ = 100, θ = 200: τc = max(200, 50) = 200,
    # kp = 100/(1·400) = 0.25, ti = min(100, 4·400 = 1600) = 100
    t = simc_tuning(1.0, 100.0, 200.0)
    assert (t.kp, t.ti_s) == pytest.approx((0.25, 100.0))
    # θ = 0: τc = τ/2, kp = τ/(K τ/2) = 2/K, ti = min(τ, 2τ) = τ
    t = simc_tuning(0.5, 300.0, 0.0)
    assert (t.kp, t.ti_s) == pytest.approx((4.0, 300.0))


def test_feedforward_gain_by_hand() -> None:
    # ρ c_p Q = 1.2·1005·100/3600 = 33.5 W/K; UA = 3.1624 W/K → k_ff = −0.0944 (the paper's D/B)
    assert pid_feedforward_gain(3.1624, 1.2, 1005.0, 100.0) == pytest.approx(-0.0944, rel=1e-4)
    assert pid_feedforward_gain(0.0, 1.2, 1005.0, 100.0) == 0.0


# ------------------------------------------------------------------------------------- discrete algebra


def test_single_increments_by_hand() -> None:
    # kp = 2, ti = 100 s, h = 10 s: from rest at e = 1, Δu = kp h/ti e = 0.2 (ΔP = 0)
    pid = PidController(PidTuning(kp=2.0, ti_s=100.0), 10.0)
    pid.reset(y=20.0, w=21.0, u=25.0)
    assert pid.step(20.0, 21.0) == pytest.approx(25.2)
    # setpoint weight b = 0.5, P only (ti = inf): w step of 1 → Δu = b kp Δw = 1
    pid = PidController(PidTuning(kp=2.0, ti_s=math.inf, b_sp=0.5), 10.0)
    pid.reset(20.0, 20.0, 25.0)
    assert pid.step(20.0, 21.0) == pytest.approx(26.0)


def test_derivative_on_measurement_filter_by_hand() -> None:
    # kp = 2, td = 50, N = 10 → Tf = 5 s, h = 10 s: Tf/(Tf+h) = 1/3, kp td/(Tf+h) = 100/15 = 6.6667
    pid = PidController(PidTuning(kp=2.0, ti_s=math.inf, td_s=50.0), 10.0)
    pid.reset(0.0, 0.0, 25.0)
    # y steps to 1: ΔP = −2, D = −6.6667 → u = 25 − 8.6667 = 16.3333
    assert pid.step(1.0, 0.0) == pytest.approx(16.333333, abs=1e-6)
    # then D = −2.2222 (ΔD = +4.4444) → 20.7778; D = −0.7407 (ΔD = +1.4815) → 22.2593
    assert pid.step(1.0, 0.0) == pytest.approx(20.777778, abs=1e-6)
    assert pid.step(1.0, 0.0) == pytest.approx(22.259259, abs=1e-6)
    for _ in range(40):
        u = pid.step(1.0, 0.0)
    assert u == pytest.approx(23.0, abs=1e-9)  # D decays to 0, P part −kp·1 stays
    # a setpoint step does not kick the derivative: Δu = kp·Δw only
    pid.reset(0.0, 0.0, 25.0)
    assert pid.step(0.0, 1.0) == pytest.approx(27.0)


def test_bumpless_reset() -> None:
    pid = PidController(_paper_tuning(), DT_S, k_ff=-0.1)
    pid.reset(y=21.0, w=21.0, u=27.3, t_out_c=-5.0)
    assert pid.step(21.0, 21.0, -5.0) == 27.3
    assert pid.u == 27.3


def test_unsaturated_loop_matches_transfer_function() -> None:
    # independent cross-check: velocity PI ↔ C(z) = kp((1 + h/ti) − z⁻¹)/(1 − z⁻¹), plant b z⁻¹/(1 − a z⁻¹)
    tn = _paper_tuning()
    kp, r = tn.kp, DT_S / tn.ti_s
    c_num, c_den = np.array([kp * (1 + r), -kp]), np.array([1.0, -1.0])
    g_num, g_den = np.array([0.0, B_GAIN]), np.array([1.0, -A_POLE])
    ol_num, ol_den = np.polymul(c_num, g_num), np.polymul(c_den, g_den)
    cl_den = np.polyadd(ol_den, ol_num)  # T(z) = L/(1 + L), in powers of z⁻¹
    n = 40
    w = 21.0 + 0.5 * (np.arange(n) >= 3)  # small step: stays inside [15, 35]
    pid = PidController(tn, DT_S)
    pid.reset(21.0, 21.0, 21.0)
    y, u = _run_discrete(pid.step, w, 21.0, d=0.0)
    _, y_tf = signal.dlsim((ol_num, cl_den, 1.0), w - 21.0)
    assert np.all((u > 15.0) & (u < 35.0))
    np.testing.assert_allclose(y - 21.0, y_tf.ravel(), atol=1e-10)


# ------------------------------------------------------------------------------------------ closed loop


def test_setpoint_step_zero_steady_state_error_with_disturbance() -> None:
    pid = PidController(_paper_tuning(), DT_S)
    y0 = 20.0
    pid.reset(y0, y0, y0 - D_LOSS / B_GAIN)  # at equilibrium: u = y − d/b
    w = np.full(120, 22.0)
    y, u = _run_discrete(pid.step, w, y0)
    assert abs(y[-1] - 22.0) < 1e-9  # integral action removes the offset of d
    assert u[-1] == pytest.approx(22.0 - D_LOSS / B_GAIN, abs=1e-8)  # 23.1886
    assert np.all((u >= 15.0) & (u <= 35.0))


def test_output_stays_within_limits() -> None:
    pid = PidController(_paper_tuning(), DT_S, u_min=16.0, u_max=30.0)
    pid.reset(21.0, 21.0, 21.0)
    w = np.r_[np.full(30, 40.0), np.full(30, 5.0), np.full(30, 21.0)]
    _, u = _run_discrete(pid.step, w, 21.0)
    assert u.min() == 16.0
    assert u.max() == 30.0


def test_anti_windup_leaves_saturation_when_error_changes_sign() -> None:
    # 100 steps at an unreachable setpoint (needs u > 35), then a reachable one below the plateau
    tn = _paper_tuning()
    w = np.r_[np.full(100, 40.0), np.full(100, 25.0)]
    u_eq = 21.0 - D_LOSS / B_GAIN
    pid = PidController(tn, DT_S)
    pid.reset(21.0, 21.0, u_eq)
    y_v, u_v = _run_discrete(pid.step, w, 21.0)
    y_p, u_p = _run_discrete(_PositionalPi(tn, DT_S, u_eq), w, 21.0)
    assert np.all(u_v[60:100] == 35.0)
    assert np.all(u_p[60:100] == 35.0)
    assert u_v[100] < 35.0  # leaves the limit at the very step the error changes sign
    n_stuck = int(np.argmax(u_p[100:] < 35.0))
    assert n_stuck > 20  # the wound-up integrator keeps the positional PI at the limit
    iae_v = np.sum(np.abs(y_v[100:] - 25.0))
    iae_p = np.sum(np.abs(y_p[100:] - 25.0))
    assert iae_v < 0.2 * iae_p
    assert abs(y_v[-1] - 25.0) < 1e-6


def test_anti_windup_smaller_overshoot_than_positional() -> None:
    # setpoint 33.5 °C is reachable (u = 33.5 + 0.3/0.2524 = 34.69 < 35) but the transient saturates
    tn = _paper_tuning()
    u_eq = 20.0 - D_LOSS / B_GAIN
    w = np.full(150, 33.5)
    pid = PidController(tn, DT_S)
    pid.reset(20.0, 20.0, u_eq)
    y_v, _ = _run_discrete(pid.step, w, 20.0)
    y_p, _ = _run_discrete(_PositionalPi(tn, DT_S, u_eq), w, 20.0)
    over_v, over_p = y_v.max() - 33.5, y_p.max() - 33.5
    assert over_p > 0.25  # windup: the positional PI rides the limit up to 35 + d/(1−a) = 33.81
    assert over_v < 0.01
    assert over_v < over_p


def test_rate_limit_respected() -> None:
    pid = PidController(_paper_tuning(), DT_S, du_max=0.5, u_init=20.0)
    w = np.r_[np.full(40, 28.0), np.full(40, 18.0)]
    _, u = _run_discrete(pid.step, w, 21.0)
    du = np.diff(np.r_[20.0, u])  # first step starts from u_init
    assert np.max(np.abs(du)) <= 0.5 + 1e-12
    assert np.max(np.abs(du)) == pytest.approx(0.5)  # the limit is active


def test_feedforward_reduces_outdoor_step_deviation() -> None:
    # one office of the paper: V = 5.5·2.5·3.5 m³, Q = 100 m³/h, facade UA = 0.0944·ρ c_p Q
    rho, cp, q_m3_per_h = 1.2, 1005.0, 100.0
    g_flow = rho * cp * q_m3_per_h / 3600.0  # 33.5 W/K
    ua = 0.0944 * g_flow
    c_j_per_k = rho * cp * 5.5 * 2.5 * 3.5
    w_c, t0_before, t0_after = 21.0, 0.0, -10.0
    decay = math.exp(-DT_S * (g_flow + ua) / c_j_per_k)

    def run(k_ff: float) -> np.ndarray:
        # exact ZOH step of C dT/dt = g_flow (Tu − T) + UA (T0 − T)
        t_room = w_c
        u0 = w_c + ua * (w_c - t0_before) / g_flow  # steady state
        pid = PidController(_paper_tuning(), DT_S, k_ff=k_ff)
        pid.reset(t_room, w_c, u0, t0_before)
        dev = []
        for k in range(80):
            t0 = t0_before if k < 10 else t0_after
            u = pid.step(t_room, w_c, t0)
            t_inf = (g_flow * u + ua * t0) / (g_flow + ua)
            t_room = t_inf + (t_room - t_inf) * decay
            dev.append(abs(t_room - w_c))
        return np.array(dev)

    k_ff = pid_feedforward_gain(ua, rho, cp, q_m3_per_h)
    peak_fb, peak_ff = run(0.0).max(), run(k_ff).max()
    assert peak_fb > 0.1  # feedback alone: the step reaches the room before the PID reacts
    assert peak_ff < 1e-9  # static compensation is exact on this plant: T stays at w
    assert peak_ff < 0.1 * peak_fb


# ---------------------------------------------------------------------------------------- bad arguments


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kp": 0.0, "ti_s": 100.0}, "kp"),
        ({"kp": math.nan, "ti_s": 100.0}, "kp"),
        ({"kp": 1.0, "ti_s": 0.0}, "ti_s"),
        ({"kp": 1.0, "ti_s": math.nan}, "ti_s"),
        ({"kp": 1.0, "ti_s": 100.0, "td_s": -1.0}, "td_s"),
        ({"kp": 1.0, "ti_s": 100.0, "n_filter": 0.0}, "n_filter"),
        ({"kp": 1.0, "ti_s": 100.0, "b_sp": 1.5}, "b_sp"),
    ],
)
def test_bad_tuning_raises(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        PidTuning(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"dt_s": 0.0}, "dt_s"),
        ({"dt_s": -1.0}, "dt_s"),
        ({"u_min": 35.0, "u_max": 15.0}, "u_min"),
        ({"du_max": 0.0}, "du_max"),
        ({"k_ff": math.inf}, "k_ff"),
        ({"u_init": 40.0}, "u_init"),
    ],
)
def test_bad_controller_args_raise(kwargs: dict, name: str) -> None:
    args = {"dt_s": 500.0, **kwargs}
    dt_s = args.pop("dt_s")
    with pytest.raises(ValueError, match=name):
        PidController(PidTuning(kp=1.0, ti_s=100.0), dt_s, **args)


def test_bad_step_and_reset_args_raise() -> None:
    pid = PidController(PidTuning(kp=1.0, ti_s=100.0), 500.0)
    with pytest.raises(ValueError, match="y must"):
        pid.step(math.nan, 21.0)
    with pytest.raises(ValueError, match="t_out_c"):
        pid.step(21.0, 21.0, math.inf)
    with pytest.raises(ValueError, match="u must"):
        pid.reset(21.0, 21.0, math.nan)
    with pytest.raises(ValueError, match="tuning"):
        PidController(None, 500.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((0.0, 100.0, 10.0), "k_gain"),
        ((1.0, 0.0, 10.0), "tau_s"),
        ((1.0, 100.0, -1.0), "theta_s"),
        ((1.0, 100.0, 10.0, -5.0), "tau_c_s"),
        ((1.0, 100.0, 0.0, 0.0), "tau_c_s"),
    ],
)
def test_bad_simc_args_raise(args: tuple, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        simc_tuning(*args)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((1.0, 0.25, 500.0), "a_pole"),
        ((0.0, 0.25, 500.0), "a_pole"),
        ((-0.5, 0.25, 500.0), "a_pole"),
        ((0.7, 0.0, 500.0), "b_gain"),
        ((0.7, 0.3, 0.0), "dt_s"),
        ((0.7, 0.3, 500.0, -1), "delay_steps"),
        ((0.7, 0.3, 500.0, 1.5), "delay_steps"),
    ],
)
def test_bad_fopdt_args_raise(args: tuple, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        fopdt_from_discrete(*args)


def test_bad_feedforward_args_raise() -> None:
    with pytest.raises(ValueError, match="airflow_m3_per_h"):
        pid_feedforward_gain(3.0, 1.2, 1005.0, 0.0)
    with pytest.raises(ValueError, match="ua_facade_w_per_k"):
        pid_feedforward_gain(-1.0, 1.2, 1005.0, 100.0)
    with pytest.raises(ValueError, match="rho_kg_per_m3"):
        pid_feedforward_gain(3.0, 0.0, 1005.0, 100.0)


# -- optimum start (pid-os) ------------------------------------------------------------------------


def _ramp_plant_run(rate_true: float, rate_guess: float, days: int, dt_s: float = 500.0) -> list[int]:
    """A room that rises at exactly ``rate_true`` K/s while below its setpoint (and holds otherwise);
    scheduled setpoint 19 → 22 °C at step 60 of each day of 172 steps. Returns, per day, the step the
    room first reaches 22 − band minus the scheduled step (0: on time)."""
    from zone_controller.pid import OptimumStart

    osr = OptimumStart(dt_s, rate_guess, band_k=0.1, alpha=1.0)
    n_day, k_on = 172, 60
    sched = np.array([22.0 if k % n_day >= k_on else 19.0 for k in range(days * n_day + osr.n_look + 2)])
    y = 19.0
    late = []
    arrived_day = -1
    for k in range(days * n_day):
        w = osr.setpoint(y, sched[k : k + osr.n_look + 1])
        if y >= 21.9 - 1e-12 and k // n_day != arrived_day and k % n_day >= k_on - 30:
            arrived_day = k // n_day
            late.append(k % n_day - k_on)
        y = min(y + rate_true * dt_s, w) if w > y else (19.0 if k % n_day == n_day - 1 else y)
    return late


@pytest.mark.parametrize("guess_factor", [0.5, 2.0])
def test_optimum_start_learns_the_recovery_rate(guess_factor: float) -> None:
    """A wrong initial rate makes the first morning early (rate guessed low) or late (high); the rate
    observed then (alpha = 1) is the true one, so from the second morning the room arrives on time to
    within one step (the schedule's grid)."""
    rate = 2.9 / (6 * 500.0)  # 2.9 K in exactly 6 steps
    late = _ramp_plant_run(rate, guess_factor * rate, days=3)
    assert len(late) == 3
    assert (late[0] < -1) if guess_factor < 1 else (late[0] > 1)
    assert all(abs(d) <= 1 for d in late[1:]), late


def test_optimum_start_rate_is_learned_from_the_observed_recovery() -> None:
    from zone_controller.pid import OptimumStart

    osr = OptimumStart(100.0, 1e-3, max_lead_s=1000.0, band_k=0.0, alpha=0.5)
    w = np.array([19.0] * 5 + [22.0] * 20)
    assert osr.setpoint(19.0, w[:11]) == 22.0  # rise 5 steps ahead, lead (3 K / 1e-3) = 3000 s ≥ 500 s
    assert osr.active
    for y in (19.5, 20.0, 21.0, 21.5):
        assert osr.setpoint(y, w[:11]) == 22.0
    assert osr.setpoint(22.0, np.full(11, 22.0)) == 22.0  # arrived after 5 steps: 3 K / 500 s observed
    assert not osr.active
    assert osr.learned == [pytest.approx(3.0 / 500.0)]
    assert osr.rate_k_per_s == pytest.approx(0.5 * 1e-3 + 0.5 * 3.0 / 500.0)


def test_pid_os_arrives_at_occupancy_start_where_pid_does_not() -> None:
    """paper-compare: with optimum start every office is within the comfort band (0.5 K) at the first
    occupied sample of both days; the plain PID starts its recovery at that sample (> 1 K short)."""
    import dataclasses as dc

    from building.scenario import load_scenario
    from orchestrator.simulate import simulate

    scn = load_scenario("paper-compare")
    out = {}
    for name, os_on in (("pid", False), ("pid-os", True)):
        st = {z.name: dc.replace(z.controller, kind="pid", pid_optimum_start=os_on) for z in scn.zones}
        res = simulate(scn, settings=st)
        occ = res.series.occupancy[: scn.n_steps, 0]
        starts = np.flatnonzero(np.diff(occ) > 0) + 1
        assert starts.size == 2
        out[name] = res.recorder.num["t_room_c"][starts] - 22.0  # (2, n_zones)
    assert np.all(out["pid-os"] > -0.5), out["pid-os"]
    assert np.all(out["pid"] < -1.0), out["pid"]
