"""The fit report of ``zonempc identify``: ``fit.json``, one PNG per zone and an overview, ``report.html``.

Per zone (``fit_<zone>.png``): the validation days, measured against the chosen order's 1-step and
n_pred-step predictions; their residuals; the supply-air unit-step response of every candidate order.
``fit_orders.png``: the n_pred-step validation RMSE of every order and zone. Headless, as the run
report (``orchestrator/report/figures.py``): Figure objects on their own Agg canvas, no pyplot.
"""

from __future__ import annotations

import html
import json
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from orchestrator.arx import predict, prediction_errors
from orchestrator.identify import IdentResult, model_summary, step_response

__all__ = ["fit_json", "write_fit_report"]


def fit_json(res: IdentResult, meta: dict[str, Any]) -> dict[str, Any]:
    """What ``fit.json`` holds: per zone every order's errors [K] and the chosen model's summary."""
    zones = {}
    for s in res.selections:
        zones[s.zone] = {
            "n_pred": s.n_pred,
            "chosen_order": s.chosen.order,
            "orders": {
                str(f.order): {"rmse_1_k": f.rmse_1, "rmse_n_pred_k": f.rmse_n, **model_summary(f.model)}
                for f in s.fits
            },
        }
    return {
        **meta,
        "n_samples": res.trend.n,
        "n_train": int(res.train.sum()),
        "n_validate": int(res.validate.sum()),
        "notes": list(res.notes),
        "zones": zones,
    }


def _save(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=72)


def _zone_figure(res: IdentResult, i: int, path: Path) -> None:
    s, d = res.selections[i], res.data[i]
    m = s.chosen.model
    _, _, starts = prediction_errors(m, d, s.n_pred, res.validate)
    pred = predict(m, d, starts, s.n_pred)
    t_h = res.trend.t_s / 3600.0
    fig = Figure(figsize=(10, 8))
    ax1, ax2, ax3 = fig.subplots(3, 1)
    ok = res.validate
    ax1.plot(t_h[ok], d.y[ok], "k-", lw=1.2, label="measured")
    ax1.plot(t_h[starts + 1], pred[:, 0], "-", lw=0.9, label="1 step ahead")
    ax1.plot(t_h[starts + s.n_pred], pred[:, -1], "-", lw=0.9, label=f"{s.n_pred} steps ahead")
    ax1.set_ylabel("room [°C]")
    ax1.set_title(f"{s.zone}: validation days, order {s.chosen.order}")
    ax1.legend(loc="best", fontsize=8)
    ax2.plot(
        t_h[starts + 1], pred[:, 0] - d.y[starts + 1], lw=0.8, label=f"1 step: RMSE {s.chosen.rmse_1:.4f} K"
    )
    ax2.plot(
        t_h[starts + s.n_pred],
        pred[:, -1] - d.y[starts + s.n_pred],
        lw=0.8,
        label=f"{s.n_pred} steps: RMSE {s.chosen.rmse_n:.4f} K",
    )
    ax2.set_ylabel("residual [K]")
    ax2.set_xlabel("time [h]")
    ax2.legend(loc="best", fontsize=8)
    n_sr = max(int(12 * 3600 / m.dt_s), 10)
    th = np.arange(1, n_sr + 1) * m.dt_s / 3600.0
    for f in s.fits:
        mark = " (chosen)" if f.order == s.chosen.order else ""
        ax3.plot(th, step_response(f.model, n_sr), label=f"order {f.order}{mark}, RMSE_n {f.rmse_n:.4f} K")
    ax3.set_xlabel("time after a +1 K supply-air step [h]")
    ax3.set_ylabel("room [K]")
    ax3.legend(loc="best", fontsize=8)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.95, bottom=0.07, hspace=0.35)
    _save(fig, path)


def _orders_figure(res: IdentResult, path: Path) -> None:
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    zones = [s.zone for s in res.selections]
    orders = sorted({f.order for s in res.selections for f in s.fits})
    w = 0.8 / max(len(orders), 1)
    x = np.arange(len(zones))
    for j, p in enumerate(orders):
        vals = [next((f.rmse_n for f in s.fits if f.order == p), np.nan) for s in res.selections]
        ax.bar(x + j * w, vals, w, label=f"order {p}")
    ax.set_xticks(x + w * (len(orders) - 1) / 2, zones)
    ax.set_yscale("log")
    ax.set_ylabel("n_pred-step validation RMSE [K]")
    ax.legend(fontsize=8)
    fig.subplots_adjust(left=0.12, right=0.98, top=0.95, bottom=0.12)
    _save(fig, path)


def write_fit_report(res: IdentResult, out_dir: Path, meta: dict[str, Any], *, figures: bool = True) -> Path:
    """Write fit.json, the PNGs and report.html into ``out_dir`` (created); return the HTML path
    (``figures=False``: fit.json only, and its path)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    info = fit_json(res, meta)
    (out_dir / "fit.json").write_text(json.dumps(info, indent=2) + "\n")
    if not figures:
        return out_dir / "fit.json"
    _orders_figure(res, out_dir / "fit_orders.png")
    rows = []
    figs = []
    for i, s in enumerate(res.selections):
        _zone_figure(res, i, out_dir / f"fit_{s.zone}.png")
        cells = " ".join(
            f"<td>{f.rmse_1:.4f}</td><td>{f.rmse_n:.4f}</td>" for f in sorted(s.fits, key=lambda f: f.order)
        )
        summ = model_summary(s.chosen.model)
        taus = summ["time_constants_s"]
        tau_txt = ", ".join(f"{t / 60:.1f} min" if t < 3600 else f"{t / 3600:.2f} h" for t in taus)  # type: ignore[union-attr]
        rows.append(
            f"<tr><td>{html.escape(s.zone)}</td><td>{s.chosen.order}</td>{cells}"
            f"<td>{summ['dc_gain']:.3f}</td><td>{html.escape(tau_txt)}</td></tr>"
        )
        figs.append(f'<h3>{html.escape(s.zone)}</h3><img src="fit_{html.escape(s.zone)}.png" alt="{s.zone}">')
    orders = sorted({f.order for s in res.selections for f in s.fits})
    head = "".join(f"<th>order {p}: 1 step</th><th>order {p}: n_pred steps</th>" for p in orders)
    notes = "".join(f"<li>{html.escape(n)}</li>" for n in res.notes)
    title = html.escape(str(meta.get("scenario", "")))
    source = html.escape(str(meta.get("source", "")))
    css = "body{font-family:sans-serif;max-width:70em;margin:1em auto}"
    css += "td,th{padding:2px 8px;border:1px solid #ccc}table{border-collapse:collapse}"
    n_fit, n_val = int(res.train.sum()), int(res.validate.sum())
    body = "\n".join(
        [
            f'<!doctype html><html><head><meta charset="utf-8"><title>identify {title}</title>',
            f"<style>{css}</style></head><body>",
            f"<h1>Identified zone models: {title}</h1>",
            f"<p>{res.trend.n} samples of {res.trend.dt_s:g} s: {n_fit} to fit, {n_val} held out (the last"
            " ones) to choose the order by the n_pred-step prediction RMSE [K]."
            f" Source: {source}.</p>",
            f"<ul>{notes}</ul>",
            f"<table><tr><th>zone</th><th>chosen order</th>{head}<th>gain B(1)/A(1)</th>"
            "<th>time constants</th></tr>",
            "".join(rows) + "</table>",
            '<h2>Validation error by order</h2><img src="fit_orders.png" alt="orders">',
            "<h2>Per zone</h2>" + "".join(figs),
            "</body></html>",
            "",
        ]
    )
    path = out_dir / "report.html"
    path.write_text(body)
    return path
