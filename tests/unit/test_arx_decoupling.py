"""The generalised decoupling of identified models (zone_controller/decoupling.py, ArxDecoupler).

With a plant equal to the identified models (the coupled ARX equations of all zones, lag-0 coupling
solved simultaneously), every decoupled zone follows its nominal local model
A y = B v(k−1) + D T0(k−1) + offset to 1e-9, whatever its neighbours do (setpoint steps in some zones,
an outdoor step). Also: the maps of the decoupler equal its recursion, and the TOML round trip.
"""

from __future__ import annotations

import numpy as np
import pytest

from building.errors import ScenarioError
from building.scenario import ControllerSettings, builtin_text, load_scenario, parse_scenario
from building.scenario.series import ZoneSchedule
from building.scenario.thermal import local_model, network_from_scenario
from building.scenario.zone_model import ZoneModel, models_toml
from orchestrator.arx import ZoneData, fit_arx
from plant_sim.thermal import CoupledPlant
from zone_controller.controller import NeighbourPlan
from zone_controller.decoupling import make_arx_decoupler
from zone_controller.excitation import excitation
from zone_controller.zone import ZoneLogic

MASS = "paper-six-offices-mass"


def _fit(name: str, order: int) -> tuple[ZoneModel, ...]:
    """Models of every office of ``name`` from a 6-day open-loop experiment."""
    scn = load_scenario(name)
    net = network_from_scenario(scn)
    n, nz = 6 * 172, net.n_zones
    tu = excitation(n, [15.0] * nz, [35.0] * nz, clock_steps=6, seed=3)
    t_out = 5 + 4 * np.sin(2 * np.pi * np.arange(n) / 172)
    plant = CoupledPlant(net, scn.dt_s, np.full(nz, 20.0))
    y = np.empty((n, nz))
    for k in range(n):
        y[k] = plant.t_room_c
        plant.step(tu[k], float(t_out[k]), np.zeros(nz), net.g_facade_w_per_k)
    out = []
    for i, z in enumerate(scn.zone_names):
        nb = {j: y[:, scn.zone_index(j)] for j in scn.neighbours(z)}
        out.append(fit_arx(ZoneData(z, scn.dt_s, y[:, i], tu[:, i], {"t_out_c": t_out}, nb), order))
    return tuple(out)


@pytest.fixture(scope="module")
def models() -> tuple[ZoneModel, ...]:
    """Second-order models of the mass building (own dynamics kept by the decoupling)."""
    return _fit(MASS, 2)


class ArxPlant:
    """The identified models as the plant: y(k+1) of all zones from their ARX equations (lag-0 coupling
    solved as one linear system)."""

    def __init__(
        self, models: tuple[ZoneModel, ...], names: tuple[str, ...], y0: np.ndarray, u0: np.ndarray, w0: float
    ) -> None:
        self.m, self.names = models, names
        n = len(names)
        self.c0 = np.zeros((n, n))
        for i, m in enumerate(models):
            for z, c in m.coupling:
                self.c0[i, names.index(z)] = c[0]
        self.y: list[np.ndarray] = [y0.copy()] * 4  # newest last
        self.u: list[np.ndarray] = [u0.copy()] * 4
        self.w: list[float] = [w0] * 4

    def step(self, u: np.ndarray, t_out: float) -> np.ndarray:
        self.u.append(u.copy())
        self.w.append(t_out)
        rhs = np.zeros(len(self.names))
        for i, m in enumerate(self.m):
            v = m.offset_c
            v -= sum(m.a[j] * self.y[-j][i] for j in range(1, m.na + 1))
            v += sum(m.b[j] * self.u[-1 - j][i] for j in range(len(m.b)))
            v += sum(c * self.w[-1 - j] for j, c in enumerate(m.d_of("t_out_c")))
            for z, c in m.coupling:
                zi = self.names.index(z)
                v += sum(c[j] * self.y[-j][zi] for j in range(1, len(c)))
            rhs[i] = v
        y = np.linalg.solve(np.eye(len(self.names)) - self.c0, rhs)
        self.y.append(y)
        return y


def _run(models: tuple[ZoneModel, ...], decoupling: bool, name: str = MASS) -> tuple[float, float]:
    """80 steps of every zone on the ARX plant; the largest |y(k+1) − nominal| and the largest move
    (nominal: the controller's CARIMA model plus the offset)."""
    text = builtin_text(name) + "\n" + models_toml(models)
    scn = parse_scenario(text, "ident.toml")
    assert scn.models == models  # the TOML round trip is exact
    names = scn.zone_names
    wide = ControllerSettings(
        t_supply_min_c=-1e3,
        t_supply_max_c=1e3,
        tc_s=1718.8,
        shift=False,
        gains_feedforward=False,
        decoupling=decoupling,
    )
    net = network_from_scenario(scn)
    zones = []
    for z in names:
        # neighbours do their own thing: setpoint steps in west (+3 K at step 20) and north (−2 K at 45)
        sp = {"west": (20, 3.0), "north": (45, -2.0)}.get(z, (10**9, 0.0))
        sched = ZoneSchedule.of_zone(scn, z)
        zl = ZoneLogic(local_model(net, z), scn.dt_s, wide, sched, 0.0, scn.model_of(z))
        zones.append((zl, sp))
    t_room = np.array([21.0, 20.0, 22.0, 19.5, 21.5, 20.5])
    nb_idx = [np.array([names.index(n) for n in zl.neighbours]) for zl, _ in zones]
    for i, (zl, _) in enumerate(zones):  # the zones' bumpless start: the steady state they assume …
        zl.begin(0, 0.0, t_room[i], t_room[nb_idx[i]], np.full(20, 5.0))
        zl._started = False  # (begin again at k = 0 below)
    # … is the plant's past: Tu(−1 …) = the zones' start supply air, T0(−1 …) = 5 °C, y(−1 …) = y(0)
    plant = ArxPlant(models, names, t_room, np.array([zl.t_supply_prev_c for zl, _ in zones]), 5.0)
    v_hist = [[zl.gpc.u_prev] * 4 for zl, _ in zones]
    y_hist = [[float(t)] * 4 for t in t_room]
    w_hist = [5.0] * 4
    plans_prev: dict[str, NeighbourPlan | None] = dict.fromkeys(names)
    worst, moved = 0.0, 0.0
    for k in range(80):
        t_out = 5.0 if k < 30 else -5.0
        fc = np.full(20, t_out)
        fc[: max(0, 30 - k)] = 5.0
        for i, (zl, (k_sp, d_sp)) in enumerate(zones):
            zl.begin(k, k * scn.dt_s, t_room[i], t_room[nb_idx[i]], fc)
            if k >= k_sp - 20:  # a setpoint step seen through the window
                zl._sp_win = zl._sp_win + d_sp * (np.arange(zl._sp_win.size) + zl._lo + k >= k_sp)
        plans = {zl.zone: zl.plan(plans_prev) for zl, _ in zones}
        cmds = [zl.command(plans) for zl, _ in zones]
        u = np.array([c.t_supply_c for c in cmds])
        new = plant.step(u, t_out)
        for i, (zl, _) in enumerate(zones):
            m, nom = zl.ident, zl.gpc.model
            assert m is not None
            v_hist[i].append(cmds[i].v)
            nominal = m.offset_c - sum(nom.a[j] * y_hist[i][-j] for j in range(1, nom.na + 1))
            nominal += sum(nom.b[j] * v_hist[i][-1 - j] for j in range(nom.b.size))
            nominal += sum(c * ([*w_hist, t_out])[-1 - j] for j, c in enumerate(nom.d))
            worst = max(worst, abs(new[i] - nominal))
            y_hist[i].append(float(new[i]))
        w_hist.append(t_out)
        moved = max(moved, float(np.max(np.abs(new - t_room))))
        t_room = new
        plans_prev = plans
    return worst, moved


def test_decoupled_zones_follow_their_nominal_models(models) -> None:  # type: ignore[no-untyped-def]
    worst, moved = _run(models, True)
    assert worst < 1e-9, worst
    assert moved > 0.5  # the building moved: the test is not vacuous
    # without the decoupling the neighbours' terms are felt: the same run misses the nominal model
    worst_nodec, _ = _run(models, False)
    assert worst_nodec > 1e-3, worst_nodec


def test_first_order_models_get_the_papers_pole() -> None:
    """First-order models of the six offices with tc_s: the nominal model is a_d = e^{−dt/Tc}, b_d = 1 − a_d
    (the physical decoupler's), and the zones follow it to 1e-9 on the ARX plant."""
    models = _fit("paper-six-offices", 1)
    scn = parse_scenario(builtin_text("paper-six-offices") + "\n" + models_toml(models), "m.toml")
    zl = ZoneLogic.from_scenario("west", scn)
    a_d = np.exp(-scn.dt_s / 1718.8)
    assert zl.gpc.model.a.tolist() == pytest.approx([1.0, -a_d], abs=1e-12)
    assert zl.gpc.model.b.tolist() == pytest.approx([1.0 - a_d], abs=1e-12)
    worst, moved = _run(models, True, "paper-six-offices")
    assert worst < 1e-9, worst
    assert moved > 0.5


def test_maps_equal_the_recursion(models) -> None:  # type: ignore[no-untyped-def]
    m = models[0]  # central: five neighbours
    nbs = load_scenario(MASS).neighbours("central")
    dec = make_arx_decoupler(m, nbs, 7)
    rng = np.random.default_rng(2)
    traj = rng.normal(20, 2, (len(nbs), 8))
    pd = rng.normal(0, 1, dec.n_past_delta)
    py = rng.normal(20, 2, (len(nbs), dec.n_past_y))
    want = dec.delta(traj, pd, py)
    got = traj.ravel() @ dec.nb_map + dec.past_vector(pd, py) @ dec.past_map
    assert np.max(np.abs(got - want)) < 1e-12
    assert np.max(np.abs(want)) > 0.1


def test_bad_model_tables() -> None:
    base = builtin_text(MASS)
    good = "[models.west]\ndt_s = 500.0\na = [1.0, -0.7]\nb = [0.2]\n"
    parse_scenario(base + good, "m.toml")
    cases = [
        (
            good.replace("500.0", "600.0"),
            "m.toml: models.west.dt_s: the model's step 600 s is not the scenario's",
        ),
        (
            good.replace("-0.7", "-1.2"),
            "m.toml: models.west.a: the model is not stable: a pole of modulus 1.2",
        ),
        (good.replace("[models.west]", "[models.wst]"), "m.toml: models.wst: unknown zone 'wst'"),
        (
            good + "coupling = { east = [0.1] }\n",
            "m.toml: models.west.coupling.east: 'east' is not a neighbour",
        ),
        (good + "d = { sun = [0.1] }\n", "m.toml: models.west.d.sun: unknown disturbance 'sun'"),
        (good.replace("b = [0.2]", "b = [0.2, 0.5]"), "m.toml: models.west.b: B has a zero of modulus 2.5"),
        (good.replace("a = [1.0, -0.7]", "a = [2.0, -0.7]"), "m.toml: models.west.a: must be monic"),
        (good + "gain = 3\n", "m.toml: models.west.gain: unknown key 'gain'"),
    ]
    for text, msg in cases:
        with pytest.raises(ScenarioError) as exc:
            parse_scenario(base + text, "m.toml")
        assert str(exc.value).startswith(msg), (str(exc.value), msg)


def test_replay_rebuilds_an_identified_zone(models) -> None:  # type: ignore[no-untyped-def]
    """A restarted zone with an identified model, replayed from the plant's rows, has the state of the
    one that ran (GPC past, the decoupling's δ and neighbour memory), and its next command is equal."""
    from building.scenario.series import compile_series, forecast_window, horizon_extra
    from orchestrator.simulate import make_zones

    scn = parse_scenario(builtin_text(MASS) + "\n" + models_toml(models), "m.toml")
    series = compile_series(scn, horizon_extra(scn))
    zones = make_zones(scn)
    names = scn.zone_names
    nb_idx = [np.array([names.index(n) for n in zl.neighbours], dtype=int) for zl in zones]
    net = network_from_scenario(scn)
    plant = CoupledPlant(net, scn.dt_s, np.array([z.t_init_c for z in scn.zones]))
    rows = []
    plans_prev: dict[str, NeighbourPlan | None] = dict.fromkeys(names)
    for k in range(90):  # past the occupancy start (k = 58) into the outdoor step (k = 79)
        t = plant.t_room_c.copy()
        fc = forecast_window(series, scn, k, 20)
        for zi, zl in enumerate(zones):
            zl.begin(k, k * scn.dt_s, t[zi], t[nb_idx[zi]], fc)
        plans = {zl.zone: zl.plan(plans_prev) for zl in zones}
        cmds = [zl.command(plans) for zl in zones]
        rows.append((k, t, fc.copy(), [c.v for c in cmds], [c.t_supply_c for c in cmds]))
        plant.step(np.array([c.t_supply_c for c in cmds]), float(series.t_out_c[k]), series.gains_w[k],
                   series.facade_ua_w_per_k[k])  # fmt: skip
        plans_prev = plans
    for zi, z in enumerate(names):
        live = zones[zi]
        assert isinstance(live, ZoneLogic)
        assert live.arx is not None
        fresh = ZoneLogic.from_scenario(z, scn)
        for k, t, fc, v, tu in rows:
            fresh.replay(k, k * scn.dt_s, t[zi], t[nb_idx[zi]], fc, v[zi], tu[zi])
        assert np.allclose(fresh.gpc.y_hist, live.gpc.y_hist, atol=1e-12)
        assert np.allclose(fresh.gpc.du_hist, live.gpc.du_hist, atol=1e-12)
        assert fresh.gpc.u_prev == pytest.approx(live.gpc.u_prev, abs=1e-12)
        assert np.allclose(fresh._past_delta, live._past_delta, atol=1e-9)
        assert np.allclose(fresh._past_y, live._past_y, atol=1e-12)
        assert fresh.t_supply_prev_c == pytest.approx(live.t_supply_prev_c, abs=1e-12)
    assert max(abs(float(d)) for zl in zones for d in zl._past_delta) > 0.05  # δ is not trivially 0


def test_docs_models_example_parses_and_is_the_true_zone() -> None:
    """docs/scenario-format.md's [models] example loads against its scenario and is close to the true
    model of west (same gain to 0.1 %, slow time constant ~4 h)."""
    import re
    from pathlib import Path

    from orchestrator.identify import physical_zone_model

    doc = (Path(__file__).parents[2] / "docs" / "scenario-format.md").read_text()
    ex = re.search(r"```toml\n(# west of paper-six-offices-mass.*?)```", doc, re.DOTALL)
    assert ex is not None
    scn = parse_scenario(builtin_text(MASS) + "\n" + ex.group(1), "doc.toml")
    m = scn.model_of("west")
    assert m is not None
    assert m.dc_gain() == pytest.approx(physical_zone_model(scn, "west").dc_gain(), rel=1e-3)
    tau_h = -scn.dt_s / np.log(np.max(np.abs(m.poles()))) / 3600
    assert 3.5 < tau_h < 4.6
