"""Closed loops with identified models (in process).

- ``paper-six-offices`` (no mass, no noise): decoupled GPC with models identified from a 7-day
  experiment follows decoupled GPC with the physical model within 0.01 K at every step and zone
  (first-order models with the paper's Tc, so the two decoupled zones are the same model up to the fit).
- ``paper-six-offices-mass`` (occupancy 8–18 h, the −10 K outdoor step of paper-compare): GPC with the
  identified models against GPC with the true model of the same order (``physical_zone_model``: exact
  ZOH of each office's 2R2C, neighbours first-order hold), GPC with the air-only physical model and
  PID and PID with optimum start; discomfort, heating and occupied IAE printed; identified no worse
  than 1.5 × true on discomfort and on occupied IAE.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest

from building.scenario import builtin_text, load_scenario, parse_scenario
from building.scenario.experiment import Excitation
from building.scenario.zone_model import ZoneModel
from orchestrator.identify import identify_in_process, physical_zone_model, with_models
from orchestrator.results import kpis_of
from orchestrator.simulate import simulate


def test_six_offices_identified_follows_true_closed_loop() -> None:
    scn = load_scenario("paper-six-offices")
    res = identify_in_process(scn, 7, Excitation(seed=1))
    assert [s.chosen.order for s in res.selections] == [1] * 6
    assert "t_out_c is constant" in res.notes[0]  # 5 °C throughout: no outdoor term
    true = simulate(scn).recorder
    ident = simulate(with_models(scn, res.models)).recorder
    dy = np.max(np.abs(ident.num["t_room_c"] - true.num["t_room_c"]))
    du = np.max(np.abs(ident.num["t_supply_c"] - true.num["t_supply_c"]))
    print(f"\nsix offices: identified vs true closed loop: max |ΔT| {dy:.2e} K, max |ΔTu| {du:.2e} K")
    assert dy < 0.01
    assert np.ptp(true.num["t_room_c"]) > 2.5  # the setpoint steps happened


@pytest.fixture(scope="module")
def mass_models() -> tuple[ZoneModel, ...]:
    return identify_in_process(load_scenario("paper-six-offices-mass"), 7, Excitation(seed=0)).models


def test_mass_building_closed_loop_comparison(
    mass_models: tuple[ZoneModel, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    scn = load_scenario("paper-six-offices-mass")
    true_models = [physical_zone_model(scn, z) for z in scn.zone_names]
    pid = {z.name: dc.replace(z.controller, kind="pid") for z in scn.zones}
    pid_os = {z.name: dc.replace(z.controller, kind="pid", pid_optimum_start=True) for z in scn.zones}
    runs = {
        "gpc, identified (order 2)": simulate(with_models(scn, mass_models)),
        "gpc, true model (order 2)": simulate(with_models(scn, true_models)),
        "gpc, air-only physical": simulate(scn),
        "pid": simulate(scn, settings=pid),
        "pid-os (optimum start)": simulate(scn, settings=pid_os),
    }
    kp = {name: kpis_of(scn, r.recorder)["total"] for name, r in runs.items()}
    with capsys.disabled():
        print("\npaper-six-offices-mass, 2 days: discomfort [K h], heating [kWh], occupied IAE [K h]")
        for name, k in kp.items():
            print(
                f"  {name:28s} {k['discomfort_kh']:8.3f} {k['heating_kwh']:8.2f} {k['iae_occupied_kh']:8.3f}"
            )
    ident, true = kp["gpc, identified (order 2)"], kp["gpc, true model (order 2)"]
    air, os_ = kp["gpc, air-only physical"], kp["pid-os (optimum start)"]
    assert ident["discomfort_kh"] <= 1.5 * true["discomfort_kh"]
    # with the paper's objective every GPC has (almost) no discomfort here: the occupied tracking error
    # tells them apart (measured: identified 0.366, true 0.394, air-only 2.762 K·h)
    assert ident["iae_occupied_kh"] <= 1.5 * true["iae_occupied_kh"]
    assert ident["iae_occupied_kh"] < 0.5 * air["iae_occupied_kh"]
    assert ident["heating_kwh"] == pytest.approx(true["heating_kwh"], rel=0.05)
    assert ident["discomfort_kh"] < os_["discomfort_kh"]  # measured 0.000 against 0.822 K·h


def test_identified_models_under_tight_limits(mass_models: tuple[ZoneModel, ...]) -> None:
    """Day 1, supply air 15–26 °C, |ΔTu| ≤ 1.5 K per step, |Δy| ≤ 0.3 K soft: the limits, through the
    generalised decoupling, hold exactly and the QP solves every step it is needed (no fallback)."""
    text = builtin_text("paper-six-offices-mass").replace("duration_s = 172800.0", "duration_s = 86400.0")
    text = text.replace(
        "gains_feedforward = true",
        "gains_feedforward = true\nt_supply_max_c = 26.0\ndt_supply_max_c = 1.5\ndt_room_max_c = 0.3",
    )
    rec = simulate(with_models(parse_scenario(text, "tight.toml"), mass_models)).recorder
    tu = rec.num["t_supply_c"]
    assert tu.min() >= 15.0 - 1e-9
    assert tu.max() <= 26.0 + 1e-9
    assert np.abs(np.diff(tu, axis=0)).max() <= 1.5 + 1e-9
    status = [s for row in rec.text["qp_status"] for s in row]
    assert status.count("Solved") > 100  # the limits bind often …
    assert not [s for s in status if s.startswith("fallback")]  # … and the QP always solves
    assert tu.max() == pytest.approx(26.0)  # the upper limit is reached
