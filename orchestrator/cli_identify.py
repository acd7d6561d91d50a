"""``zonempc identify``: zone models from an excitation experiment or from logged data.

    zonempc identify SCENARIO --days N --out models.toml          # experiment, one process per node
    zonempc identify SCENARIO --days N --out models.toml --in-process
    zonempc identify --from-csv DATA.csv --scenario SCENARIO --out models.toml

The experiment runs the scenario with an ``[excitation]`` table (orchestrator/identify.py) through the
runtime of ``zonempc run`` (router, plant and zone processes over Zenoh; ``--in-process``: the
lockstep of ``simulate``), with a progress bar. Then every zone is fitted (orchestrator/arx.py), the
order chosen on the held-out days, and written: ``--out`` (the scenario with its ``[models]``) and the
fit report (``--report-dir``, default ``<out without .toml>-fit/``: report.html, fit.json, PNGs and,
for an experiment, its run directory ``experiment/``). Bad input ends with one line and exit 1.

Mount with ``register(app)`` (cli.py does).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from building.errors import ScenarioError
from building.scenario import Scenario, load_scenario
from building.scenario.experiment import EXCITATION_KINDS, parse_excitation
from orchestrator.cli_common import Progress, fail
from orchestrator.identify import Trend

__all__ = ["identify_cmd", "register"]


def _experiment_trend(exp: Scenario, run_dir: Path, in_process: bool, connect: list[str]) -> Trend:
    """Run the experiment; return its Trend (orchestrator.identify)."""
    from building.scenario.series import compile_series
    from orchestrator.identify import trend_from_recorder

    n = exp.n_steps
    gains = np.array(compile_series(exp).gains_w[:n])
    if in_process:
        from orchestrator.results import controller_meta, write_run
        from orchestrator.simulate import simulate

        res = simulate(exp, progress=Progress(n, f"identify {exp.name} (in process)"))
        if res.interrupted:
            raise KeyboardInterrupt
        write_run(run_dir, exp, res.recorder, {"command": "identify", **controller_meta(exp)}, None)
        rec = res.recorder
        return trend_from_recorder(
            exp.zone_names, exp.dt_s, rec.t_out_c, rec.num["t_room_c"], rec.num["t_supply_c"], gains
        )
    from building.transport import bus
    from building.wire import keys
    from orchestrator.launch import RunError, run_distributed
    from orchestrator.results import finish_run
    from plant_sim.timeseries import read_csv

    b = keys.check_name(exp.name, "building")
    try:
        meta = run_distributed(
            exp,
            run_dir,
            building=b,
            connect=connect,
            make_progress=lambda: Progress(n, f"identify {exp.name}"),
        )
    except (RunError, bus.BusError) as exc:
        raise fail(f"{exc}\nthe experiment failed; logs in {run_dir / 'logs'}") from None
    meta["command"] = "identify"
    finish_run(run_dir, exp, meta)
    zones, _, t_out, num, _ = read_csv(run_dir / "timeseries.csv")
    if zones != exp.zone_names or t_out.size != n:
        raise fail(f"{run_dir / 'timeseries.csv'}: the experiment recorded {t_out.size} of {n} steps")
    return trend_from_recorder(zones, exp.dt_s, t_out, num["t_room_c"], num["t_supply_c"], gains)


def identify_cmd(
    scenario: Annotated[
        str | None, typer.Argument(help="Scenario (built-in name or TOML file) whose zones to identify.")
    ] = None,
    out: Annotated[Path, typer.Option("--out", help="Where to write the scenario with its models.")] = Path(
        "models.toml"
    ),
    days: Annotated[float, typer.Option("--days", help="Length of the experiment (days).")] = 14.0,
    from_csv: Annotated[
        Path | None,
        typer.Option(
            "--from-csv", help="Fit logged data instead: t_s, t_out_c, <zone>.t_room_c, <zone>.t_supply_c."
        ),
    ] = None,
    scheduled_gains: Annotated[
        bool,
        typer.Option(
            "--scheduled-gains",
            help="--from-csv without <zone>.gains_w columns: take the gains from the scenario's schedules"
            " at each row's t_s (t_s = 0: the scenario's Monday 00:00).",
        ),
    ] = False,
    scenario_opt: Annotated[
        str | None,
        typer.Option("--scenario", help="The scenario of --from-csv (or give it as the argument)."),
    ] = None,
    kind: Annotated[str, typer.Option("--kind", help=f"Excitation: {', '.join(EXCITATION_KINDS)}.")] = "rbs",
    amplitude_c: Annotated[
        float | None,
        typer.Option("--amplitude", help="Supply-air amplitude in K (default: half the limits' width)."),
    ] = None,
    clock_steps: Annotated[
        int, typer.Option("--clock-steps", help="Clock period of the excitation (steps).")
    ] = 6,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the excitation (zone i: seed + i).")] = 0,
    validate_days: Annotated[
        float | None,
        typer.Option("--validate-days", help="Days held out to choose the order (default: a quarter)."),
    ] = None,
    order: Annotated[
        int | None,
        typer.Option(
            "--order", min=1, max=3, help="Write this order (1-3) for every zone instead of the chosen one."
        ),
    ] = None,
    in_process: Annotated[
        bool, typer.Option("--in-process", help="Run the experiment in one process (simulate's lockstep).")
    ] = False,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Use this Zenoh router instead of embedding one.")
    ] = None,
    report_dir: Annotated[
        Path | None, typer.Option("--report-dir", help="Fit report directory (default <out>-fit/).")
    ] = None,
    report: Annotated[
        bool, typer.Option(help="Write report.html and the PNGs (fit.json is always written).")
    ] = True,
) -> None:
    """Identify every zone's model (ARX, order 1-3 chosen by n_pred-step error) from an experiment or data."""
    from orchestrator.arx import FitError
    from orchestrator.identify import (
        DataError,
        experiment_scenario,
        identify,
        models_file_text,
        trend_from_csv,
        with_order,
        with_scheduled_gains,
    )
    from orchestrator.identify_report import write_fit_report
    from plant_sim.rundir import RunDirError, claim_dir

    name = scenario_opt or scenario
    if name is None:
        raise fail("give the scenario (argument, or --scenario with --from-csv)")
    if scenario_opt and scenario and scenario_opt != scenario:
        raise fail(f"two scenarios given: {scenario!r} and --scenario {scenario_opt!r}")
    try:
        scn = load_scenario(name)
        exc_spec = parse_excitation(
            "identify",
            {"kind": kind, "clock_steps": clock_steps, "seed": seed}
            | ({} if amplitude_c is None else {"amplitude_c": amplitude_c}),
        )
    except ScenarioError as exc:
        msg = str(exc)
        for key, opt in _OPTIONS.items():
            msg = msg.replace(f"identify: excitation.{key}:", f"{opt}:")
        raise fail(msg) from None
    rdir = report_dir or out.with_name(out.name.removesuffix(".toml") + "-fit")
    try:
        claim_dir(rdir, "--report-dir")
    except RunDirError as exc:
        raise fail(str(exc)) from None
    t0 = time.perf_counter()
    meta: dict[str, object] = {"scenario": scn.name}
    try:
        if from_csv is not None:
            trend = trend_from_csv(from_csv, scn)
            meta |= {"source": str(from_csv)}
            if scheduled_gains and trend.gains_w is None:
                trend = with_scheduled_gains(trend, scn)
                meta |= {"source": f"{from_csv} (gains from the scenario's schedules)"}
        else:
            exp = experiment_scenario(scn, days, exc_spec)
            meta |= {
                "source": f"experiment: {days:g} days, {kind}, clock {clock_steps} steps, seed {seed},"
                f" amplitude {amplitude_c if amplitude_c is not None else 'half the supply-air range'}"
                f" ({'in process' if in_process else 'distributed'})"
            }
            trend = _experiment_trend(exp, rdir / "experiment", in_process, list(connect or ()))
        t_fit = time.perf_counter()
        res = identify(scn, trend, validate_days=validate_days)
        if order is not None:  # the fit of that order, whatever the validation chose
            res = with_order(res, order)
        fit_s = time.perf_counter() - t_fit
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    except DataError as exc:  # name the data it came from (the CSV reader's messages name it already)
        where = str(from_csv) if from_csv is not None else "the experiment"
        msg = str(exc)
        raise fail(msg if msg.startswith(where) else f"{where}: {msg}") from None
    except FitError as exc:  # name the data it came from
        raise fail(f"{from_csv if from_csv is not None else 'the experiment'}: {exc}") from None
    except KeyboardInterrupt:
        typer.echo(f"\ninterrupted: nothing identified; the experiment's steps are in {rdir}", err=True)
        raise typer.Exit(code=130) from None
    comments = {
        s.zone: f"{s.zone}: order {s.chosen.order} {'given' if order else 'chosen'} of"
        f" {', '.join(str(f.order) for f in s.fits)};"
        f" validation RMSE 1 step {s.chosen.rmse_1:.4f} K, {s.n_pred} steps {s.chosen.rmse_n:.4f} K"
        for s in res.selections
    }
    try:
        out.write_text(models_file_text(scn, res.models, comments))
    except OSError as exc:
        raise fail(f"--out {out}: cannot write: {exc}") from None
    html = write_fit_report(res, rdir, {**meta, "fit_s": fit_s}, figures=report)
    for s in res.selections:
        errs = ", ".join(f"order {f.order}: {f.rmse_n:.4f} K" for f in s.fits)
        typer.echo(f"{s.zone:10s} order {s.chosen.order}  {s.n_pred}-step validation RMSE  {errs}")
    for note in res.notes:
        typer.echo(f"note: {note}")
    typer.echo(
        f"fit of {len(res.selections)} zones in {fit_s:.3f} s; {time.perf_counter() - t0:.1f} s in all"
    )
    typer.echo(f"models: {out}\nreport: {html}" if report else f"models: {out}\nfit: {html}")


_OPTIONS = {"kind": "--kind", "amplitude_c": "--amplitude", "clock_steps": "--clock-steps", "seed": "--seed"}


def register(app: typer.Typer) -> None:
    app.command("identify")(identify_cmd)
