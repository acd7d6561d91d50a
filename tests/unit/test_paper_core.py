"""Closed-loop behaviour of the core (paper Fig. 1–4) in the in-process simulation.

- Fig. 1 vs Fig. 2: +3 K setpoint steps in the outer offices at different times move the central office
  by less than 0.02 K with decoupling, and by at least ten times more without.
- Fig. 3 vs Fig. 4: a −10 K outdoor step known over the horizon; the peak deviation with the eq. 11
  switch is at most 20 % of the one with Λu = 80 kept; both settle below 0.05 K.
- Integral action: no steady-state error after a setpoint step with constant unmeasured internal gains.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import pytest

from building.scenario import Scenario, load_scenario, parse_scenario
from orchestrator.simulate import simulate
from plant_sim.timeseries import Recorder


def run(scn: Scenario, **override: object) -> Recorder:
    settings = {z.name: dc.replace(z.controller, **override) for z in scn.zones}
    return simulate(scn, settings=settings).recorder


def test_fig1_fig2_decoupling_isolates_the_central_office() -> None:
    """The outer offices step by +3 K in turn (2–14 h): the central office, held at 21 °C, moves < 0.02 K
    with decoupling and >= 10x more without; then central steps by +3 K (21 h) and the outer offices,
    held, move < 0.02 K with decoupling and >= 10x more without. (GPC sees a step n_pred steps ahead:
    the windows are split n_pred steps before central's step.)"""
    scn = load_scenario("paper-decoupling")
    ci = scn.zone_index("central")
    k_c = int(75600.0 / scn.dt_s) + 1  # central's own step (21 h)
    k_split = k_c - scn.zones[ci].controller.n_pred  # central starts moving for its own step here
    outer = [scn.zone_index(z) for z in ("west", "east", "north", "above", "below")]
    with_dec = run(scn, decoupling=True)
    without = run(scn, decoupling=False)
    # every office really did step by +3 K (and reached it)
    for zi in [*outer, ci]:
        assert with_dec.num["t_room_c"][:, zi].max() > 23.9
        assert without.num["t_room_c"][:, zi].max() > 23.9

    def dev(rec: Recorder, zones: int | list[int], sl: slice) -> float:
        return float(np.abs(rec.num["t_room_c"] - rec.num["setpoint_c"])[sl, zones].max())

    before, after = slice(0, k_split), slice(k_split, None)
    dev_dec, dev_nodec = dev(with_dec, ci, before), dev(without, ci, before)
    assert dev_dec < 0.02
    assert dev_nodec >= 10 * dev_dec
    assert dev_nodec > 0.02  # the coupling is visible without decoupling
    out_dec, out_nodec = dev(with_dec, outer, after), dev(without, outer, after)
    assert out_dec < 0.02
    assert out_nodec >= 10 * out_dec
    assert out_nodec > 0.02


@pytest.fixture(scope="module")
def disturbance_runs() -> tuple[Scenario, Recorder, Recorder]:
    scn = load_scenario("paper-disturbance")
    return scn, run(scn, disturbance_comp=True), run(scn, disturbance_comp=False)


def test_fig3_fig4_disturbance_switch(disturbance_runs: tuple[Scenario, Recorder, Recorder]) -> None:
    scn, sw, keep = disturbance_runs
    (step,) = scn.outdoor_steps
    assert step.delta_c == -10.0
    k_step = math.ceil(step.t_s / scn.dt_s)  # first sample at or after the event
    # the outdoor temperature really dropped by 10 K at the step
    assert sw.t_out_c[k_step] - sw.t_out_c[k_step - 1] == pytest.approx(-10.0)
    outer = [scn.zone_index(z) for z in scn.zone_names if z != "central"]
    for rec in (sw, keep):
        dev = np.abs(rec.num["t_room_c"] - rec.num["setpoint_c"])[:, outer]
        assert dev[-10:].max() < 0.05  # settled
    dev_sw = np.abs(sw.num["t_room_c"] - sw.num["setpoint_c"])[:, outer].max()
    dev_keep = np.abs(keep.num["t_room_c"] - keep.num["setpoint_c"])[:, outer].max()
    assert dev_keep > 0.05  # with Λu = 80 kept the step shows
    assert dev_sw <= 0.2 * dev_keep
    # the switch was on around the step, and only there (horizon before, n_pred steps after)
    modes = np.array(sw.text["mode"])[:, outer[0]]
    on = np.flatnonzero(modes == "gpc-dist")
    n_pred = scn.zones[outer[0]].controller.n_pred
    assert on.min() == k_step - n_pred + 1
    assert on.max() == k_step + n_pred
    assert np.all(np.array(keep.text["mode"])[:, outer[0]] == "gpc")


def test_fig3_without_disturbance_model_peaks_highest(
    disturbance_runs: tuple[Scenario, Recorder, Recorder],
) -> None:
    """Paper Fig. 3 is an MPC *without* a disturbance model: the peak deviation after the outdoor step
    without it (``gpc-nodist``) is at least the one with the model but Λu = 80 kept (``gpc-noswitch``,
    which starts moving before the step), and both are at least the switched one (Fig. 4). Measured
    (west): 0.314 K, 0.181 K, 7e-15 K."""
    scn, sw, keep = disturbance_runs
    nodist = run(scn, disturbance_model=False, disturbance_comp=False)
    (step,) = scn.outdoor_steps
    k = math.ceil(step.t_s / scn.dt_s)
    outer = [scn.zone_index(z) for z in scn.zone_names if z != "central"]

    def peak(rec: Recorder) -> float:
        return float(np.abs(rec.num["t_room_c"] - rec.num["setpoint_c"])[k:, outer].max())

    p_nodist, p_keep, p_sw = peak(nodist), peak(keep), peak(sw)
    assert p_nodist >= p_keep >= p_sw
    assert p_nodist > 1.5 * p_keep  # not a tie: the model of the disturbance matters
    # without a disturbance model nothing moves before the step (it is not predicted) …
    before = np.abs(nodist.num["t_room_c"] - nodist.num["setpoint_c"])[:k, outer].max()
    assert before < 1e-9
    # … and the integral action still removes the offset
    assert np.abs(nodist.num["t_room_c"] - nodist.num["setpoint_c"])[-10:, outer].max() < 0.05


def test_fig3_feedforward_move_is_d_over_b(disturbance_runs: tuple[Scenario, Recorder, Recorder]) -> None:
    """With Λu = 0 the compensation is the classical feed-forward D/B: Δv = −(d/b)·ΔT0 at the step."""
    scn, sw, _ = disturbance_runs
    (step,) = scn.outdoor_steps
    k = math.ceil(step.t_s / scn.dt_s)
    zi = scn.zone_index("west")
    dv = sw.num["v"][k, zi] - sw.num["v"][k - 1, zi]
    assert dv == pytest.approx(-(0.02384 / 0.2524) * step.delta_c, rel=0.01)


TWO_ZONES = """
[scenario]
name = "gains"
description = "two zones, unmeasured gains"
dt_s = 500.0
duration_s = 86400.0
[weather]
t_out_c = 0.0
[[zones]]
name = "a"
volume_m3 = 48.125
airflow_m3_per_h = 100.0
gains_w = 250.0
setpoint_c = { kind = "steps", initial = 21.0, times_s = [20000.0], values = [23.5] }
[[zones]]
name = "b"
volume_m3 = 60.0
airflow_m3_per_h = 120.0
gains_w = { kind = "steps", initial = 0.0, times_s = [40000.0], values = [150.0] }
setpoint_c = 20.0
[[walls]]
zones = ["a", "b"]
area_m2 = 10.0
u_w_per_m2k = 1.0
[[facades]]
zone = "a"
area_m2 = 5.0
u_w_per_m2k = 1.1
"""


@pytest.mark.parametrize("decoupling", [True, False])
def test_integral_action_removes_steady_state_error(decoupling: bool) -> None:
    scn = parse_scenario(
        TWO_ZONES.replace("t_out_c = 0.0", 't_out_c = { kind = "constant", value = 0.0 }'), "two-zones.toml"
    )
    rec = run(scn, decoupling=decoupling)
    err = rec.num["t_room_c"] - rec.num["setpoint_c"]
    # both zones carry an unknown constant gain at the end; the error vanishes
    assert np.abs(err[-5:]).max() < 1e-3
    # and the gains were not negligible: they disturbed zone b visibly after they switched on
    kb = int(40000 / scn.dt_s)
    assert np.abs(err[kb : kb + 10, 1]).max() > 0.05
