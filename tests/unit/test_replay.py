"""A zone controller rebuilt from the plant's history (what a restarted zone node does) has exactly the
controller state of the one that ran uninterrupted, so it resumes GPC at once.

Replayed from the recorded rows: each zone's temperature, its neighbours', the forecast, the applied v
(the model input in every mode) and Tu. Checked with decoupling, without it, with the occupancy shift
and with the scheduled-gains feed-forward.
"""

from __future__ import annotations

import dataclasses as dc

import msgspec
import numpy as np
import pytest

from building.scenario import load_scenario
from building.scenario.series import compile_series, forecast_window, horizon_extra
from building.scenario.thermal import network_from_scenario
from orchestrator.simulate import make_zones
from plant_sim.thermal import CoupledPlant
from zone_controller.zone import ZoneLogic


@pytest.mark.parametrize("decoupling", [True, False])
def test_replay_rebuilds_the_controller_state(decoupling: bool) -> None:
    scn = load_scenario("paper-compare")  # shift, delays, gains feed-forward, an outdoor step
    settings = {z.name: dc.replace(z.controller, decoupling=decoupling) for z in scn.zones}
    series = compile_series(scn, horizon_extra(scn))
    zones = make_zones(scn, settings)
    names = scn.zone_names
    nb_idx = [np.array([names.index(n) for n in zl.neighbours], dtype=int) for zl in zones]
    plant = CoupledPlant(network_from_scenario(scn), scn.dt_s, np.array([z.t_init_c for z in scn.zones]))
    k_stop = 100  # mid-morning, after the occupancy start, during the eq. 11 window
    rows = []
    plans_prev: dict = dict.fromkeys(names)
    for k in range(k_stop):
        t = plant.t_room_c.copy()
        fc = forecast_window(series, scn, k, 20)
        for zi, zl in enumerate(zones):
            zl.begin(k, k * scn.dt_s, t[zi], t[nb_idx[zi]], fc)
        plans = {zl.zone: zl.plan(plans_prev) for zl in zones}
        cmds = [zl.command(plans) for zl in zones]
        rows.append((k, t, fc.copy(), [c.v for c in cmds], [c.t_supply_c for c in cmds]))
        tu = np.array([c.t_supply_c for c in cmds])
        plant.step(tu, float(series.t_out_c[k]), series.gains_w[k], series.facade_ua_w_per_k[k])
        plans_prev = plans
    for zi, z in enumerate(names):
        live = zones[zi]
        assert isinstance(live, ZoneLogic)
        fresh = ZoneLogic.from_scenario(z, scn, settings[z])
        for k, t, fc, v, tu in rows:
            fresh.replay(k, k * scn.dt_s, t[zi], t[nb_idx[zi]], fc, v[zi], tu[zi])
        g0, g1 = live.gpc, fresh.gpc
        assert g1.u_prev == pytest.approx(g0.u_prev, abs=1e-12)
        assert g1.v_prev == g0.v_prev
        assert g1.hold == g0.hold
        assert np.allclose(g1.y_hist, g0.y_hist, atol=1e-12)
        assert np.allclose(g1.du_hist, g0.du_hist, atol=1e-12)
        assert np.allclose(g1.dv_hist, g0.dv_hist, atol=1e-12)
        assert fresh.t_supply_prev_c == pytest.approx(live.t_supply_prev_c, abs=1e-12)
    # the run was not trivial: the controllers were moving and the eq. 11 window was open
    assert any(live.gpc.hold > 0 for live in zones if isinstance(live, ZoneLogic))


@pytest.mark.parametrize(
    ("name", "kind", "rows"),
    [("paper-disturbance", "gpc", 22), ("paper-compare", "gpc", 22), ("paper-six-offices", "pid", 1)],
)
def test_replaying_the_last_rows_only_gives_the_state_of_a_replay_from_0(
    name: str, kind: str, rows: int
) -> None:
    """What the plant's bounded history window relies on: a GPC zone's state is rebuilt exactly by its
    last n_pred + 2 rows (the CARIMA past of one or two steps, u_prev, and the eq. 11 hold of up to
    n_pred steps), a PID zone's by its last row (velocity form: the integral is the applied output).
    Checked by the next command of each zone, at every 7th step of a run."""
    from orchestrator.simulate import simulate
    from zone_controller.factory import make_zone_controller

    scn = load_scenario(name)
    scn = dc.replace(
        scn, zones=tuple(dc.replace(z, controller=dc.replace(z.controller, kind=kind)) for z in scn.zones)
    )
    assert rows == (scn.zones[0].controller.n_pred + 2 if kind == "gpc" else 1)
    rec = simulate(scn).recorder
    series = compile_series(scn, horizon_extra(scn))
    names = scn.zone_names
    n_fc = max(z.controller.n_pred for z in scn.zones)
    fcs = [forecast_window(series, scn, k, n_fc) for k in range(rec.n_done)]
    t_room, v, tu = rec.num["t_room_c"], rec.num["v"], rec.num["t_supply_c"]
    for zi, z in enumerate(names):
        nb = np.array([names.index(n) for n in scn.neighbours(z)], dtype=int)

        def replayed(k0: int, k1: int, zi: int = zi, z: str = z, nb: np.ndarray = nb) -> object:
            c = make_zone_controller(z, scn)
            dt = scn.dt_s
            for k in range(k0, k1):
                c.replay(k, k * dt, t_room[k, zi], t_room[k, nb], fcs[k], v[k, zi], tu[k, zi])
            c.begin(k1, k1 * dt, t_room[k1, zi], t_room[k1, nb], fcs[k1])
            c.plan(None)
            return msgspec.structs.replace(c.command(None), compute_s=0.0)

        for k in range(rows, rec.n_done, 7):
            assert replayed(k - rows, k) == replayed(0, k), (z, k)
