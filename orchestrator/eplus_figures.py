"""The EnergyPlus comparison of docs/figures.md ("On EnergyPlus's small office"): numbers, plots, doc block.

For the January and the July week (``eplus-small-office``, ``eplus-small-office-july``) the user's
workflow, each step the one command a user types (run here as subprocesses, in process, no Zenoh):

1. ``zonempc identify WEEK --days 14 --in-process --out models.toml --no-report``;
2. ``zonempc compare WEEK --models models.toml --controllers thermostat,pid-os,gpc-physical,gpc,central``;
3. the same experiment's first-order fits (``identify … --order 1 --out models1.toml``) and
   ``zonempc compare WEEK --models models1.toml --controllers gpc``: the row ``gpc-id1``.

Per controller (totals over the five zones): the discomfort of docs/kpis.md against the zones' comfort
range, split into its part below the range (cold) and above it (warm), heat and cold the ideal loads
reported [kWh], and ``start_dev_k`` (the worst distance outside the range in the first hour of
occupancy) [K], and the steps whose QP fell back (``qp_fallbacks``). ``compute`` returns them as
plain numbers (``docs/figures/eplus/numbers.json``), ``render_block`` the Markdown block of
docs/figures.md, ``make_pngs`` the plots.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "CONTROLLERS",
    "LABELS",
    "PNGS",
    "WEEKS",
    "compute",
    "compute_week",
    "make_all",
    "make_pngs",
    "render_block",
    "render_doc",
    "run_dir",
    "stale",
]

WEEKS = {"january": "eplus-small-office", "july": "eplus-small-office-july"}
CONTROLLERS = ("thermostat", "pid-os", "gpc-physical", "gpc-id1", "gpc", "central")  # the rows
LABELS = {
    "thermostat": "EnergyPlus ideal thermostat (energy reference)",
    "pid-os": "PID with optimum start",
    "gpc-physical": "decoupled GPC, geometric first-order models (the paper's)",
    "gpc-id1": "decoupled GPC, identified first-order models",
    "gpc": "decoupled GPC, identified models (chosen order)",
    "central": "centralised MPC, identified models (chosen order)",
}
IDENTIFY_DAYS = 14
PNGS = tuple(f"eplus_{w}_{kind}.png" for w in WEEKS for kind in ("kpis", "rooms"))
BEGIN, END = "<!-- BEGIN eplus (docs/make_eplus_figures.py) -->", "<!-- END eplus -->"
_PLOT_ZONE = "Perimeter_ZN_1"  # a long-side perimeter zone (windows: solar gains) in the time-series plots


def _zonempc(*args: str) -> str:
    """Run ``zonempc ARGS`` (this interpreter), return its stdout; RuntimeError with its stderr."""
    p = subprocess.run(
        [sys.executable, "-m", "orchestrator", *args], capture_output=True, text=True, check=False
    )
    if p.returncode != 0:
        raise RuntimeError(f"zonempc {' '.join(args)} failed ({p.returncode}): {p.stderr.strip()[-2000:]}")
    return p.stdout


def compute_week(builtin: str, work: Path) -> dict[str, Any]:
    """Identify, then compare, for one built-in week; the numbers (module docstring)."""
    from building.scenario import load_scenario
    from orchestrator.identify import apply_models
    from orchestrator.results import comfort_of, recorder_from_csv

    work.mkdir(parents=True, exist_ok=True)
    models, models1 = work / "models.toml", work / "models1.toml"
    cmp_dir = work / "compare"
    for path, extra in ((models, ()), (models1, ("--order", "1"))):
        days = ("--days", str(IDENTIFY_DAYS))
        _zonempc("identify", builtin, *days, "--in-process", "--out", str(path), "--no-report", *extra)
    main = ",".join(c for c in CONTROLLERS if c != "gpc-id1")
    _zonempc(
        "compare",
        builtin,
        "--models",
        str(models),
        "--controllers",
        main,
        "--out",
        str(cmp_dir),
        "--no-report",
    )
    _zonempc(
        "compare",
        builtin,
        "--models",
        str(models1),
        "--controllers",
        "gpc",
        "--out",
        str(work / "compare1"),
        "--no-report",
    )
    scn = apply_models(load_scenario(builtin), models)
    kpis = json.loads((cmp_dir / "comparison.json").read_text())
    kpis["gpc-id1"] = json.loads((work / "compare1" / "comparison.json").read_text())["gpc"]
    orders = {m.zone: m.na for m in scn.models}
    out: dict[str, Any] = {"orders": orders, "n_steps": scn.n_steps}
    h = scn.dt_s / 3600.0
    band = 0.5
    for c in CONTROLLERS:
        rec = recorder_from_csv(run_dir(work, c) / "timeseries.csv", scn.dt_s)
        t, occ = rec.num["t_room_c"], rec.num["occupancy"]
        rng = comfort_of(scn, rec.t_s)
        lo = rng.get("comfort_min_c", rec.num["setpoint_c"])
        hi = rng.get("comfort_max_c", rec.num["setpoint_c"])
        tot = kpis[c]["total"]
        modes = [m for row in rec.text["qp_status"] for m in row]
        out[c] = {
            "discomfort_kh": tot["discomfort_kh"],
            "below_kh": float(np.sum(occ * np.maximum(0.0, lo - band - t)) * h),
            "above_kh": float(np.sum(occ * np.maximum(0.0, t - hi - band)) * h),
            "heating_kwh": tot["heating_kwh"],
            "cooling_kwh": tot["cooling_kwh"],
            "start_dev_k": tot["start_dev_k"],
            "qp_fallbacks": sum(m.startswith("fallback") for m in modes),
        }
    return out


def run_dir(work: Path, row: str) -> Path:
    """The run directory of table row ``row`` in a week's work directory."""
    return work / "compare1" / "gpc" if row == "gpc-id1" else work / "compare" / row


def compute(work: Path) -> dict[str, Any]:
    """Both weeks: {week: compute_week(...)}."""
    return {w: compute_week(b, work / w) for w, b in WEEKS.items()}


def stale(committed: Any, fresh: Any, path: str = "", rel: float = 1e-6) -> list[str]:
    """Where ``fresh`` differs from ``committed`` (numbers to ``rel`` relative, 1e-9 absolute)."""
    if isinstance(committed, dict) and isinstance(fresh, dict):
        bad = [f"{path}{k}" for k in committed.keys() ^ fresh.keys()]
        for k in committed.keys() & fresh.keys():
            bad += stale(committed[k], fresh[k], f"{path}{k}.", rel)
        return bad
    if isinstance(committed, int | float) and isinstance(fresh, int | float):
        ok = abs(committed - fresh) <= max(1e-9, rel * max(abs(committed), abs(fresh)))
        return [] if ok else [f"{path[:-1]}: committed {committed}, code {fresh}"]
    return [] if committed == fresh else [f"{path[:-1]}: committed {committed!r}, code {fresh!r}"]


def render_block(numbers: dict[str, Any]) -> str:
    """The Markdown between BEGIN and END in docs/figures.md."""
    lines = []
    for week, builtin in WEEKS.items():
        n = numbers[week]
        orders = ", ".join(f"{z} {o}" for z, o in n["orders"].items())
        lines += [
            f"### {week.capitalize()} week (`{builtin}`, {n['n_steps']} steps)",
            "",
            f"Identified orders: {orders}.",
            "",
            "| controller | discomfort K·h | below K·h | above K·h | heat kWh | cool kWh | start dev K |",
            "|---|---|---|---|---|---|---|",
        ]
        for c in CONTROLLERS:
            r = n[c]
            lines.append(
                f"| {LABELS[c]} (`{c}`) | {r['discomfort_kh']:.2f} | {r['below_kh']:.2f} | "
                f"{r['above_kh']:.2f} | {r['heating_kwh']:.1f} | {r['cooling_kwh']:.1f} | "
                f"{r['start_dev_k']:.2f} |"
            )
        lines += [
            "",
            f"![{week}: KPIs](figures/eplus/eplus_{week}_kpis.png)",
            f"![{week}: rooms](figures/eplus/eplus_{week}_rooms.png)",
            "",
        ]
    return "\n".join(lines)


def make_pngs(numbers: dict[str, Any], work: Path, out: Path) -> None:
    """The bar charts (from ``numbers``) and the time-series plots (from the runs in ``work``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from orchestrator.results import recorder_from_csv

    out.mkdir(parents=True, exist_ok=True)
    short = {"thermostat": "thermostat", "pid-os": "PID-OS", "gpc-physical": "GPC geo 1", "gpc": "GPC id"}
    short.update({"gpc-id1": "GPC id 1", "central": "central"})
    for week in WEEKS:
        n = numbers[week]
        x = np.arange(len(CONTROLLERS))
        fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
        below = [n[c]["below_kh"] for c in CONTROLLERS]
        above = [n[c]["above_kh"] for c in CONTROLLERS]
        ax[0].bar(x, below, label="below the range (cold)", color="tab:blue")
        ax[0].bar(x, above, bottom=below, label="above the range (warm)", color="tab:red")
        ax[0].set_title("discomfort [K·h]")
        ax[0].legend(fontsize=8)
        ax[1].bar(x - 0.2, [n[c]["heating_kwh"] for c in CONTROLLERS], 0.4, label="heat", color="tab:red")
        ax[1].bar(x + 0.2, [n[c]["cooling_kwh"] for c in CONTROLLERS], 0.4, label="cold", color="tab:blue")
        ax[1].set_title("delivered by the ideal loads [kWh]")
        ax[1].legend(fontsize=8)
        ax[2].bar(x, [n[c]["start_dev_k"] for c in CONTROLLERS], color="tab:gray")
        ax[2].set_title("worst deviation, first hour of occupancy [K]")
        for a in ax:
            a.set_xticks(x, [short[c] for c in CONTROLLERS], fontsize=8)
            a.grid(axis="y", alpha=0.3)
        fig.suptitle(f"EnergyPlus small office, {week} week")
        fig.tight_layout()
        fig.savefig(out / f"eplus_{week}_kpis.png", dpi=90)
        plt.close(fig)

        fig, ax = plt.subplots(figsize=(11, 3.8))
        sp = None
        for c in CONTROLLERS:
            rec = recorder_from_csv(run_dir(work / week, c) / "timeseries.csv", 600.0)
            j = rec.zones.index(_PLOT_ZONE)
            k = slice(0, 2 * 144)  # Monday and Tuesday
            ax.plot(rec.t_s[k] / 3600.0, rec.num["t_room_c"][k, j], label=short[c], lw=1.2)
            sp = (rec.t_s[k] / 3600.0, rec.num["setpoint_c"][k, j])
        assert sp is not None
        ax.step(*sp, where="post", color="k", lw=0.8, ls="--", label="setpoint")
        ax.set_xlabel("hours from Monday 00:00")
        ax.set_ylabel(f"{_PLOT_ZONE} air [°C]")
        ax.set_title(f"{week} week, Monday and Tuesday")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncol=6)
        fig.tight_layout()
        fig.savefig(out / f"eplus_{week}_rooms.png", dpi=90)
        plt.close(fig)


def make_all(docs_dir: Path, work: Path, *, pngs: bool = True) -> dict[str, Any]:
    """Compute, write ``figures/eplus/numbers.json``, the PNGs and the block of ``figures.md``."""
    numbers = compute(work)
    fig_dir = docs_dir / "figures" / "eplus"
    fig_dir.mkdir(parents=True, exist_ok=True)
    (fig_dir / "numbers.json").write_text(json.dumps(numbers, indent=2, sort_keys=True) + "\n")
    if pngs:
        make_pngs(numbers, work, fig_dir)
    path = docs_dir / "figures.md"
    path.write_text(render_doc(path.read_text(encoding="utf-8"), numbers), encoding="utf-8")
    return numbers


def render_doc(text: str, numbers: dict[str, Any]) -> str:
    """``text`` (docs/figures.md) with its EnergyPlus block rendered from ``numbers``."""
    pat = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pat.search(text):
        raise ValueError(f"docs/figures.md has no {BEGIN} … {END} block")
    return pat.sub(lambda _: f"{BEGIN}\n{render_block(numbers)}\n{END}", text)
