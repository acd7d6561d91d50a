"""Tests of the KPIs (orchestrator/kpi.py) on small hand-built traces."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from orchestrator.kpi import Trace, compare_table, compute_kpis, kpi_table

W_C = 21.0


def _trace(
    dev_k: np.ndarray,
    *,
    dt_s: float = 900.0,
    occupancy: np.ndarray | None = None,
    t_supply_c: np.ndarray | None = None,
    airflow_m3_per_h: float | list[float] = 100.0,
    compute_s: np.ndarray | None = None,
    events_s: tuple[float, ...] = (),
) -> Trace:
    """Trace with setpoint W_C and room temperature W_C + dev_k; dev_k is (n,) or (n, nz)."""
    dev = np.asarray(dev_k, dtype=float)
    if dev.ndim == 1:
        dev = dev[:, None]
    n, nz = dev.shape
    occ = np.ones((n, nz)) if occupancy is None else np.asarray(occupancy, dtype=float).reshape(n, nz)
    tu = np.full((n, nz), W_C) if t_supply_c is None else np.asarray(t_supply_c, dtype=float).reshape(n, nz)
    return Trace(
        dt_s=dt_s,
        t_s=np.arange(n) * dt_s,
        zones=tuple("abcdefgh"[:nz]),
        t_room_c=W_C + dev,
        setpoint_c=np.full((n, nz), W_C),
        occupancy=occ,
        t_supply_c=tu,
        airflow_m3_per_h=np.broadcast_to(np.asarray(airflow_m3_per_h, dtype=float), (nz,)),
        compute_s=compute_s,
        events_s=events_s,
    )


# ------------------------------------------------------------------------------------ comfort, energy


def test_discomfort_and_iae_by_hand() -> None:
    # 4 steps of 900 s (0.25 h), deviations 0, +0.7, −1.2, +0.3 K, occupancy 0, 1, 1, 1, band 0.5 K:
    # discomfort = (0 + 0.2 + 0.7 + 0)·0.25 = 0.225 K·h; IAE occupied = (0.7 + 1.2 + 0.3)·0.25 = 0.55 K·h
    tr = _trace(np.array([0.0, 0.7, -1.2, 0.3]), occupancy=np.array([0, 1, 1, 1]))
    k = compute_kpis(tr, comfort_band_k=0.5)
    assert k["zones"]["a"]["discomfort_kh"] == pytest.approx(0.225)
    assert k["zones"]["a"]["iae_occupied_kh"] == pytest.approx(0.55)
    # band 0: discomfort = IAE; unoccupied deviations never count
    k0 = compute_kpis(
        _trace(np.array([5.0, 0.7, -1.2, 0.3]), occupancy=np.array([0, 1, 1, 1])), comfort_band_k=0
    )
    assert k0["zones"]["a"]["discomfort_kh"] == pytest.approx(0.55)


def test_discomfort_against_a_comfort_range_by_hand() -> None:
    """With a comfort range [lo, hi] the discomfort is the distance below lo − band or above hi + band.
    Four steps of 0.25 h, range [21, 24], band 0.5 K, rooms 20.0, 23.0, 25.0, 20.7 °C, all occupied:
    (0.5 + 0 + 0.5 + 0)·0.25 = 0.25 K·h; without the range (setpoint 21) the 23 and 25 °C count too:
    (0.5 + 1.5 + 3.5 + 0)·0.25 = 1.375 K·h."""
    t_room = np.array([[20.0], [23.0], [25.0], [20.7]])
    base = _trace(t_room[:, 0] - W_C)
    ranged = Trace(
        **{f: getattr(base, f) for f in ("dt_s", "t_s", "zones", "t_room_c", "setpoint_c", "occupancy")},
        t_supply_c=base.t_supply_c,
        airflow_m3_per_h=base.airflow_m3_per_h,
        comfort_min_c=np.full((4, 1), 21.0),
        comfort_max_c=np.full((4, 1), 24.0),
    )
    assert compute_kpis(ranged)["total"]["discomfort_kh"] == pytest.approx(0.25)
    assert compute_kpis(base)["total"]["discomfort_kh"] == pytest.approx(1.375)
    # the default range is the setpoint itself: the same KPIs as without one
    same = Trace(
        **{f: getattr(base, f) for f in ("dt_s", "t_s", "zones", "t_room_c", "setpoint_c", "occupancy")},
        t_supply_c=base.t_supply_c,
        airflow_m3_per_h=base.airflow_m3_per_h,
        comfort_min_c=base.setpoint_c,
        comfort_max_c=base.setpoint_c,
    )
    k1, k2 = compute_kpis(same), compute_kpis(base)
    assert k1["total"] == k2["total"]
    assert k1["settings"]["comfort_range"]
    assert not k2["settings"]["comfort_range"]
    with pytest.raises(ValueError, match="comfort_max_c"):
        Trace(
            **{f: getattr(base, f) for f in ("dt_s", "t_s", "zones", "t_room_c", "setpoint_c", "occupancy")},
            t_supply_c=base.t_supply_c,
            airflow_m3_per_h=base.airflow_m3_per_h,
            comfort_max_c=np.full((3, 1), 24.0),
        )


def test_start_deviation_by_hand() -> None:
    """``start_dev_k``: the largest distance outside the comfort range in the hour after each occupancy
    start (10-min steps: 6 samples), brute-forced here over a day with two starts; a zone never occupied
    gives 0."""
    dt_s, n = 600.0, 144
    rng = np.random.default_rng(5)
    dev = rng.uniform(-3.0, 3.0, (n, 2))
    occ = np.zeros((n, 2))
    occ[48:60, 0] = 1.0  # 08:00-10:00
    occ[84:108, 0] = 1.0  # 14:00-18:00
    k = compute_kpis(_trace(dev, dt_s=dt_s, occupancy=occ))
    expect = max(np.abs(dev[48:54, 0]).max(), np.abs(dev[84:90, 0]).max())
    assert k["zones"]["a"]["start_dev_k"] == pytest.approx(expect)
    assert k["zones"]["b"]["start_dev_k"] == 0.0
    assert k["total"]["start_dev_k"] == pytest.approx(expect)
    occ[0, 0] = 1.0  # occupied at k = 0 is no start (nothing before it)
    occ[1:48, 0] = 1.0
    k = compute_kpis(_trace(dev, dt_s=dt_s, occupancy=occ))
    assert k["zones"]["a"]["start_dev_k"] == pytest.approx(np.abs(dev[84:90, 0]).max())
    # below the range counts, inside it not: a room 1 K warm of w against [w, w + 2] is comfortable
    ranged = _trace(np.full(n, 1.0), dt_s=dt_s, occupancy=occ[:, :1])
    ranged = Trace(
        **{f: getattr(ranged, f) for f in ("dt_s", "t_s", "zones", "t_room_c", "setpoint_c", "occupancy")},
        t_supply_c=ranged.t_supply_c,
        airflow_m3_per_h=ranged.airflow_m3_per_h,
        comfort_max_c=ranged.setpoint_c + 2.0,
    )
    assert compute_kpis(ranged)["total"]["start_dev_k"] == 0.0


def test_heating_one_hour_by_hand() -> None:
    # Tu − T = +2 K for 4 × 900 s = 1 h at Q = 100 m³/h:
    # 1.2·1005·(100/3600)·2·3600 J / 3.6e6 = 241200/3.6e6 = 0.0670 kWh
    tr = _trace(np.zeros(4), t_supply_c=np.full(4, W_C + 2.0))
    k = compute_kpis(tr)["zones"]["a"]
    assert k["heating_kwh"] == pytest.approx(0.067)
    assert k["cooling_kwh"] == 0.0


def test_heating_cooling_split_by_hand() -> None:
    # ρ c_p Q = 1.2·1005·100/3600 = 33.5 W/K; Tu − T = +2, +2, −1, −2 K over 900 s each
    # heating = 33.5·(2 + 2)·900/3.6e6 = 0.0335 kWh, cooling = 33.5·(1 + 2)·900/3.6e6 = 0.025125 kWh
    dev = np.array([0.0, 0.5, -0.5, 1.0])  # the room temperature moves; only Tu − T matters
    tu = W_C + dev + np.array([2.0, 2.0, -1.0, -2.0])
    k = compute_kpis(_trace(dev, t_supply_c=tu))["zones"]["a"]
    assert k["heating_kwh"] == pytest.approx(0.0335)
    assert k["cooling_kwh"] == pytest.approx(0.025125)


def test_actuator_travel_by_hand() -> None:
    # Tu = 20, 22, 21, 21, 25 → |2| + |−1| + 0 + |4| = 7 K
    tr = _trace(np.zeros(5), t_supply_c=np.array([20.0, 22.0, 21.0, 21.0, 25.0]))
    assert compute_kpis(tr)["zones"]["a"]["actuator_travel_k"] == pytest.approx(7.0)


# ------------------------------------------------------------------------------------------- events

TAU_S = 1800.0
T_EVENT_S = 600.0
DT_EV_S = 60.0
N_EV = 480  # 8 h


def _decay_trace(events_s: tuple[float, ...] = (T_EVENT_S,)) -> Trace:
    """Zone a: e = −exp(−(t − t_e)/τ) after the event; b: 0.05 K throughout; c: 0.5 K after the event."""
    t = np.arange(N_EV) * DT_EV_S
    after = t >= T_EVENT_S
    dev = np.zeros((N_EV, 3))
    dev[after, 0] = -np.exp(-(t[after] - T_EVENT_S) / TAU_S)
    dev[:, 1] = 0.05
    dev[after, 2] = 0.5
    return _trace(dev, dt_s=DT_EV_S, events_s=events_s)


def test_peak_and_settling_on_exponential_decay() -> None:
    k = compute_kpis(_decay_trace(), settle_band_k=0.1)
    ev = k["events"][0]
    assert ev["t_s"] == T_EVENT_S
    # |e| = exp(−s/τ) crosses 0.1 at s = τ ln 10 = 1800·2.302585 = 4144.65 s; linear interpolation
    # of a convex curve errs by at most |e''|dt²/(8|e'|) = dt²/(8τ) = 0.25 s
    assert ev["zones"]["a"]["settling_s"] == pytest.approx(TAU_S * math.log(10.0), abs=0.25)
    assert ev["zones"]["a"]["peak_dev_k"] == pytest.approx(1.0)  # the sample at t_e
    assert ev["zones"]["b"] == {"peak_dev_k": pytest.approx(0.05), "settling_s": 0.0}  # never left
    assert ev["zones"]["c"]["settling_s"] is None  # never settles
    assert ev["zones"]["c"]["peak_dev_k"] == pytest.approx(0.5)
    assert k["zones"]["a"]["settling_max_s"] == pytest.approx(4144.65, abs=0.25)
    assert k["zones"]["c"]["settling_max_s"] is None
    assert k["total"]["peak_dev_k"] == pytest.approx(1.0)


def test_settling_none_when_window_too_short() -> None:
    k = compute_kpis(_decay_trace(), settle_band_k=0.1, window_s=3000.0)  # < 4144.65 s
    assert k["events"][0]["zones"]["a"]["settling_s"] is None
    assert k["events"][0]["zones"]["a"]["peak_dev_k"] == pytest.approx(1.0)
    # a wider band crosses inside the window: exp(−s/τ) = 0.3 at s = τ ln(1/0.3) = 2167.1 s
    k = compute_kpis(_decay_trace(), settle_band_k=0.3, window_s=3000.0)
    assert k["events"][0]["zones"]["a"]["settling_s"] == pytest.approx(TAU_S * math.log(1 / 0.3), abs=0.25)


def test_two_events_default_windows() -> None:
    # second event at 3 h with its own decay of amplitude 2: crossing at τ ln 20 = 5392.3 s
    t2 = 10800.0
    tr = _decay_trace()
    t = tr.t_s
    dev = tr.t_room_c - tr.setpoint_c
    dev[t >= t2, 0] = 2.0 * np.exp(-(t[t >= t2] - t2) / TAU_S)
    tr = _trace(dev, dt_s=DT_EV_S, events_s=(t2, T_EVENT_S))  # unsorted on purpose
    k = compute_kpis(tr, settle_band_k=0.1)
    assert [e["t_s"] for e in k["events"]] == [T_EVENT_S, t2]
    first, second = (e["zones"]["a"] for e in k["events"])
    # first window [600, 10800) ends before the second pulse, so its peak is still 1
    assert first["peak_dev_k"] == pytest.approx(1.0)
    assert first["settling_s"] == pytest.approx(TAU_S * math.log(10.0), abs=0.25)
    assert second["peak_dev_k"] == pytest.approx(2.0)
    assert second["settling_s"] == pytest.approx(TAU_S * math.log(20.0), abs=0.25)
    assert k["zones"]["a"]["peak_dev_k"] == pytest.approx(2.0)
    assert k["zones"]["a"]["settling_max_s"] == pytest.approx(5392.3, abs=0.3)


def test_event_after_end_of_trace_gives_none() -> None:
    k = compute_kpis(_decay_trace(events_s=(1e6,)))
    assert k["events"][0]["zones"]["a"] == {"peak_dev_k": None, "settling_s": None}


def test_no_events() -> None:
    k = compute_kpis(_trace(np.zeros(4)))
    assert k["events"] == []
    assert k["zones"]["a"]["peak_dev_k"] is None
    assert k["total"]["peak_dev_k"] is None


# ------------------------------------------------------------------------------------- compute time


def test_compute_time_quantiles_by_hand() -> None:
    # zone a: 1..100 ms; zone b: 2, 4, ..., 200 ms; dt = 10 s
    ms = np.arange(1, 101) * 1e-3
    comp = np.column_stack([ms, 2 * ms])
    k = compute_kpis(_trace(np.zeros((100, 2)), dt_s=10.0, compute_s=comp))
    a = k["zones"]["a"]
    # linear percentile at h = 99·0.99 = 98.01 → x[98] + 0.01(x[99] − x[98]) = 99 + 0.01 = 99.01 ms
    assert a["compute_median_s"] == pytest.approx(50.5e-3)
    assert a["compute_p99_s"] == pytest.approx(99.01e-3)
    assert a["compute_ratio"] == pytest.approx(99.01e-3 / 10.0)
    assert k["zones"]["b"]["compute_p99_s"] == pytest.approx(198.02e-3)
    # pooled 200 samples: 150 values ≤ 100 ms (evens twice), then 102, 104, ..., 200 at indices 150..199.
    # p99 at h = 199·0.99 = 197.01: x[197] = 102 + 2·47 = 196, x[198] = 198 → 196.02 ms.
    # median at h = 99.5: values 1..66 fill 3·33 = 99 slots, so x[99] = 67, x[100] = 68 → 67.5 ms
    tot = k["total"]
    assert tot["compute_p99_s"] == pytest.approx(196.02e-3)
    assert tot["compute_median_s"] == pytest.approx(67.5e-3)
    assert tot["compute_ratio"] == pytest.approx(196.02e-4)


def test_compute_time_drops_nan_samples_and_is_absent_without_data() -> None:
    comp = np.array([[0.1], [np.nan], [0.3]])
    k = compute_kpis(_trace(np.zeros(3), compute_s=comp))
    assert k["zones"]["a"]["compute_median_s"] == pytest.approx(0.2)
    assert "compute_p99_s" not in compute_kpis(_trace(np.zeros(3)))["total"]


# --------------------------------------------------------------------------------- totals and format


def test_totals_and_independent_loop_cross_check() -> None:
    rng = np.random.default_rng(7)
    n, nz, dt_s = 50, 3, 300.0
    dev = rng.normal(0.0, 0.8, (n, nz))
    occ = (rng.random((n, nz)) > 0.4).astype(float)
    tu = W_C + rng.normal(0.0, 3.0, (n, nz))
    flows = [100.0, 150.0, 80.0]
    tr = _trace(dev, dt_s=dt_s, occupancy=occ, t_supply_c=tu, airflow_m3_per_h=flows, events_s=(3000.0,))
    k = compute_kpis(tr, comfort_band_k=0.5)
    for j, zone in enumerate(tr.zones):
        disc = iae = heat = cool = travel = 0.0
        for i in range(n):  # plain loops, sample by sample
            e = abs(dev[i, j])
            disc += occ[i, j] * max(0.0, e - 0.5) * dt_s / 3600
            iae += occ[i, j] * e * dt_s / 3600
            p_w = 1.2 * 1005.0 * flows[j] / 3600 * (tu[i, j] - (W_C + dev[i, j]))
            heat += max(p_w, 0.0) * dt_s / 3.6e6
            cool += max(-p_w, 0.0) * dt_s / 3.6e6
            if i:
                travel += abs(tu[i, j] - tu[i - 1, j])
        z = k["zones"][zone]
        assert (z["discomfort_kh"], z["iae_occupied_kh"]) == pytest.approx((disc, iae))
        assert (z["heating_kwh"], z["cooling_kwh"], z["actuator_travel_k"]) == pytest.approx(
            (heat, cool, travel)
        )
        assert z["peak_dev_k"] == pytest.approx(np.abs(dev[10:, j]).max())  # t ≥ 3000 s ↔ k ≥ 10
    for key in ("discomfort_kh", "iae_occupied_kh", "heating_kwh", "cooling_kwh", "actuator_travel_k"):
        assert k["total"][key] == pytest.approx(sum(z[key] for z in k["zones"].values()))
    assert k["total"]["peak_dev_k"] == max(z["peak_dev_k"] for z in k["zones"].values())


def test_result_is_json_serialisable_with_nan_as_none() -> None:
    tr = _decay_trace()
    tr = Trace(
        **{f: getattr(tr, f) for f in Trace.__slots__ if f != "compute_s"},
        compute_s=np.full((N_EV, 3), np.nan),
    )
    k = compute_kpis(tr, window_s=3000.0)
    text = json.dumps(k, allow_nan=False)
    back = json.loads(text)
    assert back == k
    assert back["events"][0]["zones"]["c"]["settling_s"] is None
    assert back["total"]["compute_p99_s"] is None
    assert back["settings"]["window_s"] == 3000.0
    assert all(type(v) is float for v in back["zones"]["a"].values() if v is not None)


def test_kpi_table_and_compare_table() -> None:
    k = compute_kpis(_trace(np.array([0.0, 0.7, -1.2, 0.3]), occupancy=np.array([0, 1, 1, 1])))
    table = kpi_table(k)
    lines = table.splitlines()
    assert lines[0].split()[0] == "zone"
    assert "discomf K·h" in lines[0]
    assert "peak dev K" in lines[0]
    assert [ln.split()[0] for ln in lines[2:]] == ["a", "total"]
    assert lines[2].split()[1:3] == ["0.225", "0.550"]
    assert lines[2].split()[-1] == "-"  # no events → no peak
    assert len({len(ln) for ln in lines}) == 1  # fixed width
    k2 = compute_kpis(_decay_trace())
    cmp = compare_table({"gpc": k2, "pid": k})
    rows = cmp.splitlines()
    assert rows[0].split()[0] == "controller"
    assert [r.split()[0] for r in rows[2:]] == ["gpc", "pid"]
    assert "1.000" in rows[2]  # gpc's total peak deviation


@pytest.mark.parametrize(
    ("field", "value", "name"),
    [
        ("dt_s", 0.0, "dt_s"),
        ("t_s", np.array([0.0, 900.0, 1900.0, 2700.0]), "t_s"),
        ("setpoint_c", np.zeros((3, 1)), "setpoint_c"),
        ("t_room_c", np.array([[21.0], [np.nan], [21.0], [21.0]]), "t_room_c"),
        ("occupancy", np.full((4, 1), 2.0), "occupancy"),
        ("airflow_m3_per_h", np.array([100.0, 100.0]), "airflow_m3_per_h"),
        ("compute_s", np.zeros((4, 2)), "compute_s"),
        ("zones", ("a", "a"), "zones"),
    ],
)
def test_bad_trace_raises(field: str, value: object, name: str) -> None:
    good = _trace(np.zeros(4))
    kwargs = {f: getattr(good, f) for f in Trace.__slots__}
    kwargs[field] = value
    with pytest.raises(ValueError, match=name):
        Trace(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"comfort_band_k": -0.1}, "comfort_band_k"),
        ({"settle_band_k": 0.0}, "settle_band_k"),
        ({"window_s": -5.0}, "window_s"),
    ],
)
def test_bad_kpi_args_raise(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        compute_kpis(_trace(np.zeros(4)), **kwargs)
