"""The report pages: KPI, event and metadata tables, and the self-contained ``report.html``.

:func:`make_report` writes into a run directory (see ``orchestrator.report.load``)::

    temperatures.png   room temperature, setpoint, occupancy per zone; outdoor temperature on top
    supply_air.png     supply-air temperature with its limits and the steps where a limit was active
    v_limits.png       the virtual input v in its band [v_min, v_max] (paper Fig. 7)
    modes.png          controller mode, active constraints and occupancy shift per zone over time
    predictions.png    predicted trajectories (paper Fig. 5), only when plans.npz is present
    report.html        metadata, KPI tables, the figures with captions; no external resources

A compare directory (``zonempc compare``) holds one run directory per controller plus
``comparison.json`` (``{controller: kpis}``) and ``comparison.csv``; :func:`make_comparison_report`
writes ``kpi_bars.png``, one ``cmp_<zone>.png`` per zone and ``report.html`` there (and, by default,
each controller's own report in its sub-directory). The figures are drawn by
``orchestrator.report.figures``.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from orchestrator.report.figures import (
    plot_cmp_zone,
    plot_kpi_bars,
    plot_modes,
    plot_predictions,
    plot_supply_air,
    plot_temperatures,
    plot_v_limits,
)
from orchestrator.report.load import ReportError, RunData, load_run, read_json

__all__ = ["make_comparison_report", "make_report"]


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto;
       max-width: 1150px; color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.15em; margin-top: 1.8em;
     border-bottom: 1px solid #ddd; padding-bottom: 0.2em; }
table { border-collapse: collapse; font-size: 0.88em; margin: 0.5em 0; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; }
th { background: #f3f3f3; text-align: center; } td.num { text-align: right;
     font-variant-numeric: tabular-nums; } td.key { font-weight: 600; }
tr.total td { font-weight: 700; background: #fafafa; border-top: 2px solid #999; }
figure { margin: 1em 0 2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; margin-top: 0.3em; max-width: 1100px; }
.note { color: #8a5a00; font-size: 0.9em; } .small { font-size: 0.85em; color: #555; }
table.inner { font-size: 0.95em; margin: 0; } table.inner td, table.inner th { padding: 0.1em 0.4em; }
"""


def _ms(x: float) -> float:
    return 1e3 * x


# (kpi key, header, format, transform)
_KPI_COLUMNS: tuple[tuple[str, str, str, Callable[[float], float] | None], ...] = (
    ("discomfort_kh", "discomfort [K·h]", "{:.3f}", None),
    ("iae_occupied_kh", "IAE occupied [K·h]", "{:.3f}", None),
    ("heating_kwh", "heating [kWh]", "{:.3f}", None),
    ("cooling_kwh", "cooling [kWh]", "{:.3f}", None),
    ("actuator_travel_k", "travel [K]", "{:.2f}", None),
    ("peak_dev_k", "peak dev. [K]", "{:.3f}", None),
    ("settling_max_s", "settling max [s]", "{:.0f}", None),
    ("compute_median_s", "compute median [ms]", "{:.3f}", _ms),
    ("compute_p99_s", "compute p99 [ms]", "{:.3f}", _ms),
)


def _fmt(value: Any, fmt: str, transform: Callable[[float], float] | None = None) -> str:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        return "–"
    return fmt.format(transform(value) if transform else value)


def _kpi_table_html(rows: Sequence[tuple[str, Mapping[str, Any]]], first: str, total_last: bool) -> str:
    cols = [c for c in _KPI_COLUMNS if any(isinstance(r.get(c[0]), int | float) for _, r in rows)]
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h, _, _ in cols)
    out = [f"<table><thead><tr><th>{html.escape(first)}</th>{head}</tr></thead><tbody>"]
    for i, (name, r) in enumerate(rows):
        cls = ' class="total"' if total_last and i == len(rows) - 1 else ""
        cells = "".join(f'<td class="num">{html.escape(_fmt(r.get(k), f, tr))}</td>' for k, _, f, tr in cols)
        out.append(f'<tr{cls}><td class="key">{html.escape(name)}</td>{cells}</tr>')
    out.append("</tbody></table>")
    return "\n".join(out)


def _events_table_html(kpis: Mapping[str, Any], zones: Sequence[str]) -> str:
    events = [e for e in kpis.get("events", []) or [] if isinstance(e, dict)]
    if not events:
        return ""
    head = "".join(f"<th>{html.escape(z)}</th>" for z in zones)
    out = [
        "<table><thead><tr><th>event at [h]</th>" + head + "</tr></thead><tbody>",
    ]
    for ev in events:
        per = ev.get("zones", {}) or {}
        cells = []
        for z in zones:
            d = per.get(z, {}) or {}
            cells.append(
                f'<td class="num">{_fmt(d.get("peak_dev_k"), "{:.3f}")} K / '
                f"{_fmt(d.get('settling_s'), '{:.0f}')} s</td>"
            )
        out.append(f'<tr><td class="num">{_fmt(ev.get("t_s"), "{:.2f}", lambda t: t / 3600)}</td>')
        out.append("".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return (
        "<p class='small'>Per disturbance event: peak |T − w| / settling time into the settle band "
        "(“–”: not settled within the window).</p>\n" + "\n".join(out)
    )


def _scalar_text(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return "–" if value is None else ("yes" if value else "no")
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(_scalar_text(v) for v in value)
    return str(value)


def _value_html(value: Any, depth: int = 0) -> str:
    """A run.json value for a person: scalars as text, a dict of dicts (per zone, per node) as a table
    with a row per entry and a column per field, any other dict as a key/value table (nested)."""
    if not isinstance(value, dict):
        if isinstance(value, list | tuple) and any(isinstance(v, dict) for v in value):
            return "<br>".join(_value_html(v, depth + 1) for v in value)
        return html.escape(_scalar_text(value))
    if not value:
        return "–"
    if depth < 3 and all(isinstance(v, dict) for v in value.values()):
        cols: list[str] = []
        for v in value.values():
            cols += [c for c in v if c not in cols]
        head = "".join(f"<th>{html.escape(str(c))}</th>" for c in ["", *cols])
        rows = [
            "<tr><td class='key'>" + html.escape(str(k)) + "</td>"
            + "".join(f"<td>{_value_html(v.get(c, ''), depth + 1)}</td>" for c in cols)
            + "</tr>"
            for k, v in value.items()
        ]  # fmt: skip
        return f"<table class='inner'><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"
    rows = [
        f"<tr><td class='key'>{html.escape(str(k))}</td><td>{_value_html(v, depth + 1)}</td></tr>"
        for k, v in value.items()
    ]
    return f"<table class='inner'><tbody>{''.join(rows)}</tbody></table>"


def _meta_table_html(meta: Mapping[str, Any]) -> str:
    """run.json as a table a person reads: nested statistics (per zone, per node) as sub-tables."""
    rows = [
        f'<tr><td class="key">{html.escape(str(key))}</td><td>{_value_html(value)}</td></tr>'
        for key, value in meta.items()
    ]
    return "<table><tbody>\n" + "\n".join(rows) + "\n</tbody></table>"


def _settings_note(kpis: Mapping[str, Any]) -> str:
    s = kpis.get("settings", {}) or {}
    parts = []
    if "comfort_band_k" in s:
        parts.append(f"comfort band ±{_fmt(s.get('comfort_band_k'), '{:g}')} K")
    if "settle_band_k" in s:
        parts.append(f"settle band ±{_fmt(s.get('settle_band_k'), '{:g}')} K")
    if "n_steps" in s and "dt_s" in s:
        parts.append(f"{s['n_steps']} steps of {_fmt(s.get('dt_s'), '{:g}')} s")
    if not parts:
        return ""
    return f"<p class='small'>KPI settings: {html.escape(', '.join(parts))} (definitions: docs/kpis.md).</p>"


def _figure_html(name: str, heading: str, caption: str) -> str:
    return (
        f'<h2>{html.escape(heading)}</h2>\n<figure><img src="{html.escape(name)}" '
        f'alt="{html.escape(heading)}">\n<figcaption>{html.escape(caption)}</figcaption></figure>'
    )


def _page(title: str, body: Sequence[str]) -> str:
    stamp = time.strftime("%Y-%m-%d %H:%M:%S")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<h1>{html.escape(title)}</h1>\n<p class='small'>Generated by zonempc on "
        f"{html.escape(stamp)}.</p>\n" + "\n".join(body) + "\n</body>\n</html>\n"
    )


def _default_title(meta: Mapping[str, Any], fallback: str) -> str:
    scenario = meta.get("scenario") or fallback
    controller = meta.get("controller")
    return f"{scenario} — {controller}" if controller else str(scenario)


# --------------------------------------------------------------------------------------------- public


def _write_run_report(run: RunData, title: str | None) -> Path:
    out = run.path
    figures: list[tuple[str, str, Callable[[RunData, Path], str | None]]] = [
        ("temperatures.png", "Room temperatures", plot_temperatures),
        ("supply_air.png", "Supply-air temperature and limits", plot_supply_air),
        ("v_limits.png", "Virtual input v and its limits (Fig. 7)", plot_v_limits),
        ("modes.png", "Controller modes, constraints and shift", plot_modes),
        ("predictions.png", "Predictions (Fig. 5)", plot_predictions),
    ]
    body: list[str] = ["<h2>Run</h2>", _meta_table_html(run.meta)]
    notes = list(run.notes)
    zones_k = run.kpis.get("zones", {}) or {}
    total_k = run.kpis.get("total", {}) or {}
    rows = [(z, zones_k.get(z, {}) or {}) for z in run.zones] + [("total", total_k)]
    body += ["<h2>Key performance indicators</h2>", _kpi_table_html(rows, "zone", total_last=True)]
    body.append(_settings_note(run.kpis))
    body.append(_events_table_html(run.kpis, run.zones))
    fig_html = []
    for name, heading, plot in figures:
        caption = plot(run, out / name)
        if caption is None:
            (out / name).unlink(missing_ok=True)  # a stale figure from an earlier report
            if name == "predictions.png":
                notes.append("no plans.npz: predictions (Fig. 5) not plotted")
            elif name == "v_limits.png":
                notes.append("no finite v_min/v_max in any zone: v-limits not plotted")
            else:
                notes.append(f"no data for {name}")
            continue
        fig_html.append(_figure_html(name, heading, caption))
    if notes:
        body.append("<p class='note'>" + "<br>".join(html.escape(n) for n in notes) + "</p>")
    body += fig_html
    page = _page(title or _default_title(run.meta, run.path.name), body)
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def make_report(run_dir: Path, *, title: str | None = None) -> Path:
    """Write the PNGs and ``report.html`` of a run directory into it.

    Parameters
    ----------
    run_dir : Path
        A run directory (``timeseries.csv``, ``kpis.json``, ``run.json``; optional ``scenario.toml``,
        ``plans.npz``).
    title : str, optional
        Page title; default ``"<scenario> — <controller>"`` from run.json.

    Returns
    -------
    Path
        ``run_dir / "report.html"``.

    Raises
    ------
    ReportError
        When a required file is missing or unreadable (the message names it).
    """
    return _write_run_report(load_run(Path(run_dir)), title)


def make_comparison_report(cmp_dir: Path, *, sub_reports: bool = True) -> Path:
    """Write ``kpi_bars.png``, ``cmp_<zone>.png`` and ``report.html`` of a compare directory.

    Parameters
    ----------
    cmp_dir : Path
        Holds ``comparison.json`` (``{controller: kpis}``), optionally ``comparison.csv``, and one run
        directory per controller named after it.
    sub_reports : bool
        Also write each controller's own report into its sub-directory (linked from the page).

    Returns
    -------
    Path
        ``cmp_dir / "report.html"``.

    Raises
    ------
    ReportError
        When ``comparison.json`` or a controller's run directory (or a file in it) is missing.
    """
    cmp_dir = Path(cmp_dir)
    if not cmp_dir.is_dir():
        raise ReportError(f"compare directory {cmp_dir} does not exist")
    results = read_json(cmp_dir / "comparison.json")
    if not results:
        raise ReportError(f"{cmp_dir / 'comparison.json'}: no controllers in it")
    for name, k in results.items():
        if not isinstance(k, dict) or "total" not in k:
            raise ReportError(f"{cmp_dir / 'comparison.json'}: entry {name!r} is not a KPI dict with 'total'")
    runs: dict[str, RunData] = {}
    for name in results:
        sub = cmp_dir / name
        if not sub.is_dir():
            raise ReportError(f"run directory {name}/ of controller {name!r} missing in {cmp_dir}")
        runs[name] = load_run(sub)

    plot_kpi_bars(results, cmp_dir / "kpi_bars.png")
    zones: list[str] = []
    for run in runs.values():
        zones += [z for z in run.zones if z not in zones]
    for zone in zones:
        plot_cmp_zone(runs, zone, cmp_dir / f"cmp_{zone}.png")

    body = ["<h2>Controllers</h2>"]
    meta_rows = []
    for name, run in runs.items():
        link = ""
        if sub_reports:
            _write_run_report(run, None)
            link = f' (<a href="{html.escape(name)}/report.html">report</a>)'
        desc = ", ".join(
            f"{k}: {run.meta[k]}"
            for k in ("scenario", "controller", "command", "steps_done")
            if k in run.meta
        )
        meta_rows.append(f"<li><b>{html.escape(name)}</b>{link}: {html.escape(desc)}</li>")
    body.append("<ul>" + "\n".join(meta_rows) + "</ul>")
    body.append("<h2>Key performance indicators (totals over zones)</h2>")
    body.append(
        _kpi_table_html([(n, k["total"]) for n, k in results.items()], "controller", total_last=False)
    )
    first = next(iter(results.values()))
    body.append(_settings_note(first))
    if (cmp_dir / "comparison.csv").is_file():
        body.append(
            "<p class='small'>The same totals as CSV: <a href='comparison.csv'>comparison.csv</a>.</p>"
        )
    body.append(
        _figure_html(
            "kpi_bars.png",
            "KPIs per controller",
            "Totals over all zones; lower is better in every panel. Discomfort counts only the "
            "occupied deviation outside the comfort band, IAE all occupied deviation; travel is the "
            "summed supply-air movement (actuator wear).",
        )
    )
    for zone in zones:
        body.append(
            _figure_html(
                f"cmp_{zone}.png",
                f"Zone {zone}",
                f"Room temperature (top) and supply air (bottom) of zone {zone} under each controller, "
                "with the setpoint (dashed) and occupied periods (green). Compare the transients after "
                "setpoint steps and disturbances, and how hard each controller drives the supply air.",
            )
        )
    ref_meta = next(iter(runs.values())).meta
    title = f"{ref_meta.get('scenario') or cmp_dir.name} — comparison of {', '.join(results)}"
    path = cmp_dir / "report.html"
    path.write_text(_page(title, body), encoding="utf-8")
    return path
