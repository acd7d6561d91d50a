"""EnergyPlus as the plant's engine (plant_sim.energyplus.engine), on the wheel's small office: the
lockstep through the callback, the actuators, the forecast, and how it fails. Short runs (a few hours
of 10-min steps); skipped without ``zonempc[energyplus]``."""

from __future__ import annotations

import dataclasses
import datetime as dt
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pyenergyplus")

from building.scenario import builtin_text, parse_scenario
from orchestrator.simulate import simulate
from plant_sim.energyplus.engine import (
    EnergyPlusEngine,
    EnergyPlusError,
    EngineConfig,
    find_data_file,
    zone_mass_flow,
)
from plant_sim.engine import EngineError

ZONES = ("Core_ZN", "Perimeter_ZN_1", "Perimeter_ZN_2", "Perimeter_ZN_3", "Perimeter_ZN_4")
VOL = np.array([456.455, 346.0225, 205.265, 346.0225, 205.265])


def _engine(n_steps: int, work: Path, **kw: Any) -> EnergyPlusEngine:
    """The small office under a test configuration; EnergyPlus's files in ``work`` (kept)."""
    cfg = EngineConfig(
        ZONES,
        600.0,
        dt.date(2006, 1, 9),
        n_steps,
        8,
        zone_mass_flow(1.2, 4 * VOL),
        np.full(5, 15.0),
        np.full(5, 35.0),
        np.full(5, 21.0),
    )
    cfg = dataclasses.replace(
        cfg, **{k: v for k, v in kw.items() if k in {f.name for f in dataclasses.fields(cfg)}}
    )
    return EnergyPlusEngine(
        cfg,
        find_data_file("RefBldgSmallOfficeNew2004_Chicago.idf", "model"),
        find_data_file("USA_IL_Chicago-OHare.Intl.AP.725300_TMY3.epw", "weather"),
        edit=kw.get("edit"),
        fault=kw.get("fault"),
        work=work,
    )


def test_lockstep_actuators_forecast_and_heat(tmp_path: Path) -> None:
    n = 30
    e = _engine(n, tmp_path)
    rng = np.random.default_rng(7)
    cmds, rooms, outs, fcs = [], [], [], []
    for k in range(n):
        t_room, t_out, fc = e.observe(k)
        rooms.append(t_room)
        outs.append(t_out)
        fcs.append(fc)
        c = rng.uniform(5.0, 45.0, 5)  # beyond the limits on both sides
        cmds.append(c)
        e.apply(k, c)
    stats = e.finish()
    assert e.weekday == 2  # EnergyPlus's Monday: the run period starts on the calendar's date
    # what EnergyPlus reports as supplied is the command clipped to [15, 35] °C
    np.testing.assert_array_equal(e.t_supply_c, np.clip(np.array(cmds), 15.0, 35.0))
    # the forecast of step k is the outdoor temperature EnergyPlus then uses at k + j (perfect)
    for k in range(n - 8):
        np.testing.assert_allclose(fcs[k], outs[k : k + 8], atol=1e-12)
    assert -30.0 < min(outs) < max(outs) < 10.0  # Chicago in January
    # warm-up held the building near t_init_c = 21 °C
    assert np.all(np.abs(rooms[0] - 21.0) < 2.0)
    # the ideal loads heat when the supply is above the room and cool when below: the signs of their
    # reported rates follow the sign of Tu − T at the end of the step, where |Tu − T| > 0.5 K
    t_end = np.array(rooms[1:])
    tu = e.t_supply_c[: n - 1]
    q = (e.heating_w - e.cooling_w)[: n - 1]
    clear = np.abs(tu - t_end) > 0.5
    assert clear.sum() > 50
    assert np.all(np.sign(q[clear]) == np.sign((tu - t_end)[clear]))
    # and their magnitude is m·cp·ΔT within 10 % (moist air cp, EnergyPlus's zone air at the system step)
    m = zone_mass_flow(1.2, 4 * VOL)
    ratio = q[clear] / (np.broadcast_to(m, tu.shape)[clear] * (tu - t_end)[clear])
    assert np.median(ratio) == pytest.approx(1005.0, rel=0.1)
    heat = e.heating_w.sum(axis=0) * 600.0 / 3.6e6
    assert stats["ideal_loads_heating_kwh"]["Core_ZN"] == pytest.approx(heat[0])
    assert not np.isnan(e.heating_w).any()


def test_a_callback_that_raises_stops_energyplus(tmp_path: Path) -> None:
    e = _engine(10, tmp_path, fault={"kind": "raise", "step": 2})
    for k in range(2):
        e.observe(k)
        e.apply(k, np.full(5, 25.0))
    with pytest.raises(
        EnergyPlusError, match=r"a callback raised at step 2: RuntimeError: injected fault at step 2"
    ):
        e.observe(2)
    proc = e.proc
    assert proc is not None
    assert proc.wait(timeout=10) == 0  # EnergyPlus was stopped (stop_simulation), not left running on
    e.finish()


def test_a_hung_energyplus_is_stopped_by_the_deadline(tmp_path: Path) -> None:
    e = _engine(10, tmp_path, step_timeout_s=0.5, fault={"kind": "hang", "step": 1})
    e.observe(0)
    e.apply(0, np.full(5, 25.0))
    t0 = time.perf_counter()
    with pytest.raises(EnergyPlusError, match=r"^EnergyPlus gave no step 1 within 0.5 s \(hung\?\)"):
        e.observe(1)
    assert time.perf_counter() - t0 < 10.0  # the deadline, not forever (0.5 s and the kill when quiet)
    proc = e.proc
    assert proc is not None
    assert proc.wait(timeout=10) < 0  # killed
    e.finish()


def test_a_crashed_energyplus_is_reported(tmp_path: Path) -> None:
    e = _engine(10, tmp_path, fault={"kind": "crash", "step": 3})
    for k in range(3):
        e.observe(k)
        e.apply(k, np.full(5, 25.0))
    with pytest.raises(
        EnergyPlusError, match=r"^EnergyPlus crashed \(signal 11\) before step 3; from .*eplusout.err"
    ):
        e.observe(3)
    e.finish()


def test_a_severe_error_shows_the_err_file(tmp_path: Path) -> None:
    def broken(model: dict[str, Any]) -> None:
        people = next(iter(model["People"].values()))
        people["number_of_people_schedule_name"] = "NO_SUCH_SCHEDULE"

    e = _engine(5, tmp_path, edit=broken)
    e.start()
    with pytest.raises(EnergyPlusError) as exc:
        e.observe(0)
    msg = str(exc.value)
    # this EnergyPlus build crashes on a fatal input error; either way the .err file's lines are shown
    assert re.match(
        r"EnergyPlus (failed \(exit \d+\)|crashed \(signal 11\)) before step 0; from .*eplusout.err:\n", msg
    )
    assert "** Severe  **" in msg
    assert "NO_SUCH_SCHEDULE" in msg
    e.finish()


def test_a_zone_not_in_the_building_lists_the_buildings_zones() -> None:
    text = builtin_text("eplus-small-office").replace("Perimeter_ZN_4", "Perimeter_ZN_5")
    text = re.sub(r"(?m)^duration_s\s*=.*$", "duration_s = 3600.0", text)
    scn = parse_scenario(text, "odd.toml")
    with pytest.raises(EngineError) as exc:
        simulate(scn)
    assert str(exc.value) == (
        "odd.toml: zone 'Perimeter_ZN_5' is not in the building (its zones: Core_ZN, Perimeter_ZN_1,"
        " Perimeter_ZN_2, Perimeter_ZN_3, Perimeter_ZN_4)"
    )


def test_a_step_that_waits_for_the_plant_is_not_a_hang(tmp_path: Path) -> None:
    """The plant may open step 0 long after EnergyPlus reached it (zones slow to come up): the step
    waiting in the pipe is taken, whatever the start deadline."""
    import select

    e = _engine(3, tmp_path)
    e.start()
    ready, _, _ = select.select([e._rd], [], [], 120.0)  # step 0 is in the pipe
    assert ready
    e.cfg = dataclasses.replace(e.cfg, start_timeout_s=0.5)
    time.sleep(0.6)  # past the start deadline
    t_room, _, _ = e.observe(0)
    assert t_room.shape == (5,)
    e.apply(0, np.full(5, 25.0))
    e.observe(1)
    e.finish()


def test_the_ideal_thermostat_reference_tracks_its_setpoints() -> None:
    """EnergyPlus's own dual-setpoint thermostat on the ideal loads (the energy reference): two
    January days of eplus-small-office; heating to the scenario's 21 / 17 °C within one step, never
    above the IDF's cooling setpoint (24 °C occupied, 26.7 °C otherwise)."""
    from building.scenario import load_scenario
    from plant_sim.energyplus.engine import from_scenario

    scn = dataclasses.replace(load_scenario("eplus-small-office"), duration_s=2 * 86400.0)
    n = scn.n_steps
    e = from_scenario(scn, n, 1, thermostat_cooling="CLGSETP_SCH")
    stats = e.run_free()
    t = np.arange(n) * scn.dt_s
    sp = np.array([z.setpoint_c.sample(t) for z in scn.zones]).T  # (n, nz)
    assert not np.isnan(e.t_room_c).any()
    step_up = np.vstack([np.zeros((1, 5), bool), np.diff(sp, axis=0) > 0])  # 8:00: 17 -> 21 °C
    assert step_up.sum() == 2 * 5
    # T(k) is the start of step k: the first step of a setpoint rise is still below it
    assert np.all(e.t_room_c[~step_up] >= sp[~step_up] - 0.05)
    assert np.all(e.t_room_c[step_up] < sp[step_up])
    hour = (t % 86400) / 3600
    cool = np.where((hour >= 6) & (hour < 22), 24.0, 26.7)  # CLGSETP_SCH on weekdays
    assert np.all(e.t_room_c <= cool[:, None] + 0.05)
    heat = stats["ideal_loads_heating_kwh"]
    assert heat["Perimeter_ZN_3"] > heat["Core_ZN"] > 0.0  # the north facade loses most; the core gains
    assert e.weekday == -1  # free run: no step handed over
