"""Run several controllers on the same scenario and compare their KPIs.

Controllers (names for ``--controllers``):

- ``gpc``               the scenario's decoupled GPC (as configured: shift, constraints, eq. 11), on
                        the scenario's ``[models]`` when it has them (``--models``)
- ``gpc-physical``      the same GPC on the model the scenario's physics implies (eq. 2: first order
                        for an air-only zone, the paper's), ``[models]`` ignored
- ``gpc-nodecoupling``  the same GPC on each zone's own coupled model, decoupling off
- ``gpc-nodist``        the same GPC without a disturbance model in its predictor (no D, no eq. 11
                        switch): the MPC of paper Fig. 3
- ``gpc-noswitch``      the same GPC with its disturbance model but Λu kept (no eq. 11 switch)
- ``gpc-noshift``       the same GPC without the occupancy shift: paper Fig. 6, classic GPC
- ``pid``               the PID baseline on the supply air (zone_controller.pid_zone), no feed-forward
- ``pid-ff``            the PID baseline with the static outdoor feed-forward
- ``pid-os``            the PID baseline with optimum start (a learned lead time on scheduled setpoint
                        rises, as building automation systems run PID); no feed-forward
- ``central``           one centralised MPC on the full coupled model (orchestrator.central), on the
                        identified models when the scenario has them (orchestrator.central_arx)
- ``thermostat``        EnergyPlus only: no controller, the ideal loads on EnergyPlus's own dual-setpoint
                        thermostat, the zones' comfort range as its heating and cooling setpoints (the
                        model's ``CLGSETP_SCH`` for cooling when the zones give no range): perfect
                        tracking, the energy reference

Every controller is the same in all zones, whatever ``kind`` the scenario gives them (a ``gpc*`` entry
runs GPC in a scenario of PID zones, with the scenario's GPC settings); its name is the ``controller``
of the run's ``run.json``.

Layout of the output directory::

    <controller>/        a run directory each (timeseries.csv, kpis.json, …)
    comparison.csv       one row per controller, the total KPIs as columns
    comparison.json      {controller: kpis}
"""

from __future__ import annotations

import csv
import dataclasses as dc
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from building.scenario import Scenario
from orchestrator.results import write_run
from orchestrator.simulate import simulate

__all__ = [
    "CONTROLLERS",
    "TOTAL_COLUMNS",
    "check_controllers",
    "closed_loop_j",
    "compare",
    "parse_controllers",
    "thermostat_run",
]

CONTROLLERS: dict[str, dict[str, Any]] = {
    "gpc": {"kind": "gpc"},
    "gpc-nodecoupling": {"kind": "gpc", "decoupling": False},
    "gpc-nodist": {"kind": "gpc", "disturbance_model": False, "disturbance_comp": False},
    "gpc-noswitch": {"kind": "gpc", "disturbance_comp": False},
    "gpc-noshift": {"kind": "gpc", "shift": False},
    "pid": {"kind": "pid", "pid_feedforward": False},
    "pid-ff": {"kind": "pid", "pid_feedforward": True},
    "pid-os": {"kind": "pid", "pid_feedforward": False, "pid_optimum_start": True},
    "central": {},
    "gpc-physical": {"kind": "gpc"},
    "thermostat": {},
}
THERMOSTAT_COOLING = "CLGSETP_SCH"  # the DOE reference buildings' cooling setpoint schedule
TOTAL_COLUMNS = (
    "discomfort_kh",
    "iae_occupied_kh",
    "heating_kwh",
    "cooling_kwh",
    "actuator_travel_k",
    "peak_dev_k",
    "start_dev_k",
    "compute_median_s",
    "compute_p99_s",
    "compute_ratio",
)


def closed_loop_j(scn: Scenario, rec: Any) -> float:
    """The zones' J summed over the run, as it happened: Σ_k Σ_i λy,i (T_i(k+1) − w_i(k+1))² +
    λu,i Δv_i(k)², v the command's ``v`` (the zone's model input: GPC's v, the central MPC's zones' v;
    Tu for PID), λu,i = 0 at steps in an eq. 11 mode (``-dist``), each zone's own weights."""
    import numpy as np

    n = rec.n_done
    t = rec.num["t_room_c"][:n]
    w = rec.num["setpoint_c"][:n]
    v = rec.num["v"][:n]
    lam_y = np.array([z.controller.lambda_y for z in scn.zones])
    lam_u = np.array([z.controller.lambda_u for z in scn.zones])
    dist = np.array([["-dist" in m for m in row] for row in rec.text["mode"][:n]], dtype=bool)
    track = float(np.sum(lam_y * (t[1:] - w[1:]) ** 2))
    dv = np.diff(v, axis=0)
    move = float(np.sum(np.where(dist[1:], 0.0, lam_u) * dv**2))
    return track + move


def parse_controllers(text: str) -> list[str]:
    """Split and check a comma-separated controller list; raises ValueError naming the bad entry."""
    names = [c.strip() for c in text.split(",") if c.strip()]
    if not names:
        raise ValueError("--controllers: give at least one controller")
    for c in names:
        if c not in CONTROLLERS:
            raise ValueError(f"--controllers: unknown controller {c!r} (known: {', '.join(CONTROLLERS)})")
    if len(set(names)) != len(names):
        raise ValueError(f"--controllers: a controller is listed twice in {text!r}")
    return names


def check_controllers(scn: Scenario, names: Sequence[str]) -> None:
    """Raise ValueError (one line) when a controller of ``names`` cannot run on ``scn``."""
    if "thermostat" in names and scn.plant_engine != "energyplus":
        raise ValueError(
            f"--controllers: 'thermostat' is EnergyPlus's own thermostat; {scn.name} runs engine "
            f'{scn.plant_engine!r} (it needs [plant] engine = "energyplus")'
        )


def compare(
    scn: Scenario,
    controllers: Sequence[str],
    out: Path,
    *,
    progress: Callable[[str, int], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every controller on ``scn``; write the run directories and the comparison; return the KPIs."""
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for name in controllers:
        cb = (lambda n, _name=name: progress(_name, n)) if progress is not None else None
        t0 = time.perf_counter()
        if name == "thermostat":
            rec, engine = thermostat_run(scn)
            if cb is not None:
                cb(scn.n_steps)
            wall = time.perf_counter() - t0
            meta = {"command": "compare", "controller": name, "wall_s": wall, "interrupted": False}
            results[name] = write_run(out / name, scn, rec, meta, None, engine)
            results[name]["closed_loop_j"] = None
            continue
        if name == "central":
            res = simulate(scn, central=True, progress=cb)
        elif name == "gpc-physical":
            settings = {z.name: dc.replace(z.controller, kind="gpc") for z in scn.zones}
            res = simulate(dc.replace(scn, models=()), settings=settings, progress=cb)
        else:
            over = CONTROLLERS[name]
            settings = {z.name: dc.replace(z.controller, **over) for z in scn.zones}
            res = simulate(scn, settings=settings, progress=cb)
        wall = time.perf_counter() - t0
        meta = {"command": "compare", "controller": name, "wall_s": wall, "interrupted": res.interrupted}
        results[name] = write_run(out / name, scn, res.recorder, meta, res.plans, res.engine)
        results[name]["closed_loop_j"] = closed_loop_j(scn, res.recorder)
        if res.interrupted:  # Ctrl-C: this controller's steps so far are written; stop here
            raise KeyboardInterrupt
    (out / "comparison.json").write_text(json.dumps(results, indent=2) + "\n")
    with (out / "comparison.csv").open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["controller", *TOTAL_COLUMNS])
        for name, k in results.items():
            tot = k["total"]
            wr.writerow([name, *("" if tot.get(c) is None else f"{tot[c]:.6g}" for c in TOTAL_COLUMNS)])
    return results


def thermostat_run(scn: Scenario) -> tuple[Any, dict[str, Any]]:
    """EnergyPlus's own ideal thermostat on ``scn`` (``[plant] engine = "energyplus"``): a recorder of
    the run (rooms, the supply air the ideal loads reported, mode ``thermostat``) and the engine's
    statistics (its heat). Raises ValueError for another engine, ``EngineError`` as a run does."""
    import numpy as np

    from building.wire.messages import NO_RUN, Command
    from plant_sim.timeseries import Recorder

    check_controllers(scn, ["thermostat"])
    from plant_sim.energyplus.engine import COMFORT, from_scenario

    n = scn.n_steps
    ranged = any(z.comfort_min_c is not None or z.comfort_max_c is not None for z in scn.zones)
    eng = from_scenario(scn, n, 1, thermostat_cooling=COMFORT if ranged else THERMOSTAT_COOLING)
    stats = eng.run_free()
    rec = Recorder(scn.zone_names, n, scn.dt_s)
    t = rec.t_s
    sp = np.array([z.setpoint_c.sample(t) for z in scn.zones]).T
    occ = np.array([z.occupancy.sample(t) for z in scn.zones]).T
    # an idle ideal loads unit reports no supply temperature: the room's (no heat either way)
    tu = np.where(np.isfinite(eng.t_supply_c), eng.t_supply_c, eng.t_room_c)
    for k in range(n):
        cmds = [
            Command(
                run=NO_RUN,
                zone=z.name,
                k=k,
                t_supply_c=float(tu[k, i]),
                v=float(tu[k, i]),
                mode="thermostat",
                shift=0,
                qp_status="none",
                v_min=float(z.controller.t_supply_min_c),
                v_max=float(z.controller.t_supply_max_c),
                active=0,
                stale=0,
                compute_s=0.0,
            )
            for i, z in enumerate(scn.zones)
        ]
        rec.record_step(k, float(eng.t_out_c[k]), eng.t_room_c[k], sp[k], occ[k], cmds, [False] * len(cmds))
    rec.n_done = n
    return rec, stats


def gap_lines(results: dict[str, dict[str, Any]]) -> list[str]:
    """Human-readable gaps: GPC vs PID and PID with optimum start on discomfort, and GPC vs the
    centralised MPC."""
    lines = []
    tot = {n: k["total"] for n, k in results.items()}
    for pid in ("pid", "pid-os"):
        if "gpc" in tot and pid in tot:
            d_g, d_p = tot["gpc"]["discomfort_kh"], tot[pid]["discomfort_kh"]
            if d_p and d_p > 0:
                lines.append(
                    f"discomfort: gpc {d_g:.3f} K·h vs {pid} {d_p:.3f} K·h "
                    f"({100 * (1 - d_g / d_p):.0f} % less)"
                )
    if "gpc" in tot and "central" in tot:
        g, c = tot["gpc"], tot["central"]
        lines.append(
            f"gap to central MPC: discomfort {g['discomfort_kh'] - c['discomfort_kh']:+.3f} K·h, "
            f"heating {g['heating_kwh'] - c['heating_kwh']:+.3f} kWh, "
            f"cooling {g['cooling_kwh'] - c['cooling_kwh']:+.3f} kWh"
        )
        jg, jc = results["gpc"].get("closed_loop_j"), results["central"].get("closed_loop_j")
        if jg is not None and jc is not None:
            lines.append(f"closed-loop J (the zones' J summed over the run): gpc {jg:.4g}, central {jc:.4g}")
    return lines
