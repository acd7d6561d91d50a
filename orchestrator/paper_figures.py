"""Every committed figure (docs/figures/*.png) and every number in docs/figures.md, from the code.

``python docs/make_figures.py`` (or :func:`make_all`) runs the commands behind the figures, copies the
PNGs the reports draw into ``docs/figures/``, writes the numbers behind them to
``docs/figures/numbers.json`` and renders the generated blocks of ``docs/figures.md`` (between
``<!-- BEGIN generated -->`` and ``<!-- END generated -->``) from them and the template
``docs/figures.template.md`` (``str.format`` fields ``{group[key]}``). The figure-freshness test
(``tests/unit/test_figures_fresh.py``) recomputes the numbers and compares them with the JSON, and
renders the docs from the JSON and compares them with the committed files.

Numbers come in groups (:data:`GROUPS`), one function each, every function self-contained (it runs
its own simulations), so a test can recompute one group alone. ``slow`` groups (the winter week:
about half a minute) are recomputed by the script; the test recomputes them only with
``ZONEMPC_FIGURES_ALL=1``.
"""

from __future__ import annotations

import dataclasses as dc
import json
import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from building.scenario import Scenario, load_scenario
from orchestrator.compare import compare
from orchestrator.results import kpis_of, write_run
from orchestrator.simulate import simulate

__all__ = ["FIGURES", "GROUPS", "compute", "make_all", "render_docs", "stale"]

Numbers = dict[str, float]


def _sim(scn: Scenario, **over: Any) -> Any:
    settings = {z.name: dc.replace(z.controller, **over) for z in scn.zones}
    return simulate(scn, settings=settings).recorder


def _dev(rec: Any, zi: int | list[int], lo: int = 0) -> float:
    return float(np.abs(rec.num["t_room_c"] - rec.num["setpoint_c"])[lo:, zi].max())


def fig1_2() -> Numbers:
    """paper-decoupling: the central office's largest deviation while the outer offices step (before it
    starts moving for its own step, n_pred steps ahead of it), and the outer offices' largest deviation
    from then on, with and without decoupling."""
    scn = load_scenario("paper-decoupling")
    ci = scn.zone_index("central")
    k_split = int(75600.0 / scn.dt_s) + 1 - scn.zones[ci].controller.n_pred
    outer = [scn.zone_index(z) for z in scn.zone_names if z != "central"]
    dec, nodec = _sim(scn), _sim(scn, decoupling=False)

    def dev(rec: Any, zi: int | list[int], sl: slice) -> float:
        return float(np.abs(rec.num["t_room_c"] - rec.num["setpoint_c"])[sl, zi].max())

    before, after = slice(0, k_split), slice(k_split, None)
    return {
        "central_dev_dec_k": dev(dec, ci, before),
        "central_dev_nodec_k": dev(nodec, ci, before),
        "outer_dev_dec_k": dev(dec, outer, after),
        "outer_dev_nodec_k": dev(nodec, outer, after),
    }


def fig3_4() -> Numbers:
    """paper-disturbance: peak deviation of the outer offices after the outdoor step."""
    scn = load_scenario("paper-disturbance")
    k = math.ceil(scn.outdoor_steps[0].t_s / scn.dt_s)
    outer = [scn.zone_index(z) for z in scn.zone_names if z != "central"]
    return {
        "peak_switch_k": _dev(_sim(scn), outer, k),
        "peak_noswitch_k": _dev(_sim(scn, disturbance_comp=False), outer, k),
        "peak_nodist_k": _dev(_sim(scn, disturbance_comp=False, disturbance_model=False), outer, k),
    }


def _arrival(rec: Any, zi: int) -> tuple[float, int]:
    occ = rec.num["occupancy"][:, zi]
    t, w = rec.num["t_room_c"][:, zi], rec.num["setpoint_c"][:, zi]
    ks = int(np.flatnonzero(np.diff(occ) > 0)[0] + 1)
    lo = max(ks - 30, 0)
    first = int(np.flatnonzero(np.abs(t[lo : ks + 30] - w[ks]) <= 0.2)[0]) + lo
    return float(t[ks] - w[ks]), first - ks


def fig5_6() -> Numbers:
    """paper-occupancy, west office: error at the first occupied sample and the first step within
    0.2 K (relative to occupancy start), with the shift and without (classic GPC); δu = 0.1 without
    δy,unocc for the extension's justification."""
    scn = load_scenario("paper-occupancy")
    wi = scn.zone_index("west")
    e_s, f_s = _arrival(_sim(scn), wi)
    e_c, f_c = _arrival(_sim(scn, shift=False), wi)
    e_01, f_01 = _arrival(_sim(scn, delta_u=0.1), wi)
    e_u, f_u = _arrival(_sim(scn, delta_u=0.1, delta_y_unocc=0.1), wi)
    return {
        "shift_err_k": e_s, "shift_first_steps": f_s, "classic_err_k": e_c, "classic_first_steps": f_c,
        "du01_err_k": e_01, "du01_first_steps": f_01, "du01_unocc_err_k": e_u, "du01_unocc_first_steps": f_u,
    }  # fmt: skip


def fig7() -> Numbers:
    """paper-constrained: the supply-air range and the share of zone-steps that skipped the solver."""
    scn = load_scenario("paper-constrained")
    rec = simulate(scn).recorder
    tu = rec.num["t_supply_c"]
    st = [s for row in rec.text["qp_status"] for s in row]
    return {
        "tu_min_c": float(tu.min()),
        "tu_max_c": float(tu.max()),
        "skipped_share": st.count("skipped") / len(st),
    }


def _compare_numbers(name: str, controllers: list[str], variants: dict[str, dict[str, Any]]) -> Numbers:
    scn = load_scenario(name)
    out: Numbers = {}
    with tempfile.TemporaryDirectory() as tmp:
        res = compare(scn, controllers, Path(tmp))
    for c, k in res.items():
        tot = k["total"]
        for key in ("discomfort_kh", "iae_occupied_kh", "heating_kwh", "cooling_kwh"):
            out[f"{c}.{key}"] = float(tot[key])
        out[f"{c}.closed_loop_j"] = float(k["closed_loop_j"])
        facade = sorted({f.zone for f in scn.facades})
        t_step = scn.outdoor_steps[0].t_s
        (ev,) = [e for e in k["events"] if e["t_s"] == t_step]
        out[f"{c}.peak_after_step_k"] = max(float(ev["zones"][z]["peak_dev_k"]) for z in facade)
    for v, over in variants.items():
        rec = _sim(scn, **over)
        out[f"{v}.discomfort_kh"] = float(kpis_of(scn, rec)["total"]["discomfort_kh"])
        out[f"{v}.heating_kwh"] = float(kpis_of(scn, rec)["total"]["heating_kwh"])
    return out


def paper_compare() -> Numbers:
    """paper-compare (the paper's objective): every controller, and GPC with each extension."""
    return _compare_numbers(
        "paper-compare",
        ["gpc", "gpc-nodecoupling", "pid", "pid-os", "central"],
        {
            "gpc+ff": {"gains_feedforward": True},
            "gpc+delays": {"shift_delays": 15},
            "gpc+both": {"gains_feedforward": True, "shift_delays": 15},
        },
    )


def winter_week() -> Numbers:
    """winter-week (extensions on): every controller, and GPC with each extension off."""
    return _compare_numbers(
        "winter-week",
        ["gpc", "pid", "pid-os", "central"],
        {
            "gpc-paperJ": {"gains_feedforward": False, "shift_delays": 0, "delta_y_unocc": 0.0},
            "gpc-noff": {"gains_feedforward": False},
            "gpc-nodelays": {"shift_delays": 0},
            "gpc-nounocc": {"delta_y_unocc": 0.0},
        },
    )


GROUPS: dict[str, tuple[Callable[[], Numbers], bool]] = {
    "fig1_2": (fig1_2, False),
    "fig3_4": (fig3_4, False),
    "fig5_6": (fig5_6, False),
    "fig7": (fig7, False),
    "paper_compare": (paper_compare, False),
    "winter_week": (winter_week, True),
}
"""name → (function, slow)."""

# committed PNG → (command kind, scenario, controllers, the report's file it copies, numbers group)
FIGURES: dict[str, tuple[str, str, tuple[str, ...], str, str]] = {
    "fig1-2_decoupling_central.png": (
        "compare", "paper-decoupling", ("gpc", "gpc-nodecoupling"), "cmp_central.png", "fig1_2"),
    "fig3-4_disturbance_west.png": (
        "compare", "paper-disturbance", ("gpc", "gpc-nodist", "gpc-noswitch"), "cmp_west.png", "fig3_4"),
    "fig5_predictions.png": ("simulate", "paper-occupancy", (), "predictions.png", "fig5_6"),
    "fig6_shift_west.png": ("compare", "paper-occupancy", ("gpc", "gpc-noshift"), "cmp_west.png", "fig5_6"),
    "fig7_v_limits.png": ("simulate", "paper-constrained", (), "v_limits.png", "fig7"),
    "fig7_supply_air.png": ("simulate", "paper-constrained", (), "supply_air.png", "fig7"),
    "compare_kpi_bars.png": (
        "compare", "paper-compare", ("gpc", "gpc-nodecoupling", "pid", "pid-os", "central"), "kpi_bars.png",
        "paper_compare"),
}  # fmt: skip


def compute(groups: list[str] | None = None) -> dict[str, Numbers]:
    """The numbers of ``groups`` (default: all)."""
    return {g: GROUPS[g][0]() for g in (groups or list(GROUPS))}


def stale(committed: Numbers, fresh: Numbers, rel: float = 1e-6, abs_: float = 1e-9) -> list[str]:
    """The keys whose committed value differs from the fresh one (or that one side lacks)."""
    bad = sorted(set(committed) ^ set(fresh))
    for key in sorted(set(committed) & set(fresh)):
        a, b = committed[key], fresh[key]
        if not abs(a - b) <= abs_ + rel * max(abs(a), abs(b)):
            bad.append(f"{key}: committed {a!r}, code {b!r}")
    return bad


# -- docs ---------------------------------------------------------------------------------------------
_BEGIN, _END = "<!-- BEGIN generated -->", "<!-- END generated -->"


def _fmt(numbers: dict[str, Numbers]) -> dict[str, Any]:
    class Group(dict[str, Any]):
        def __missing__(self, key: str) -> Any:
            raise KeyError(f"numbers.json has no {key!r}")

    out: dict[str, Any] = {g: Group(v) for g, v in numbers.items()}
    gaps: dict[str, float] = {}
    for g in ("paper_compare", "winter_week"):
        n = numbers[g]
        gaps[f"{g}.gpc_minus_pidos_kh"] = n["gpc.discomfort_kh"] - n["pid-os.discomfort_kh"]
        gaps[f"{g}.gpc_minus_central_kh"] = n["gpc.discomfort_kh"] - n["central.discomfort_kh"]
        gaps[f"{g}.j_gpc_over_central_pct"] = 100.0 * (
            n["gpc.closed_loop_j"] / n["central.closed_loop_j"] - 1.0
        )
    out["gap"] = Group(gaps)
    return out


def render_docs(numbers: dict[str, Numbers], docs_dir: Path) -> dict[Path, str]:
    """The docs with their generated blocks rendered from ``numbers``: {path: new text}."""
    path = docs_dir / "figures.md"
    text = path.read_text(encoding="utf-8")
    a, b = text.index(_BEGIN) + len(_BEGIN), text.index(_END)
    block = (docs_dir / "figures.template.md").read_text(encoding="utf-8").format_map(_fmt(numbers))
    return {path: text[:a] + "\n" + block + text[b:]}


def _figure_pngs(out: Path, work: Path) -> None:
    """Run the commands behind the committed figures into ``work`` and copy their PNGs to ``out``."""
    from orchestrator.compare import compare as run_compare
    from orchestrator.report import make_comparison_report, make_report

    done: dict[tuple[str, str, tuple[str, ...]], Path] = {}
    for png, (kind, scenario, controllers, source, _) in FIGURES.items():
        key = (kind, scenario, controllers)
        if key not in done:
            d = work / f"{kind}-{scenario}-{len(done)}"
            scn = load_scenario(scenario)
            if kind == "compare":
                run_compare(scn, list(controllers), d)
                make_comparison_report(d, sub_reports=False)
            else:
                res = simulate(scn)
                write_run(d, scn, res.recorder, {"command": "simulate", "controller": "gpc"}, res.plans)
                make_report(d)
            done[key] = d
        shutil.copyfile(done[key] / source, out / png)


def make_all(
    docs_dir: Path, *, pngs: bool = True, numbers: dict[str, Numbers] | None = None
) -> dict[str, Numbers]:
    """Regenerate the committed PNGs, ``figures/numbers.json`` and the generated doc blocks
    (``numbers`` given: render those instead of computing them)."""
    fig_dir = docs_dir / "figures"
    numbers = compute() if numbers is None else numbers
    (fig_dir / "numbers.json").write_text(json.dumps(numbers, indent=2, sort_keys=True) + "\n")
    for path, text in render_docs(numbers, docs_dir).items():
        path.write_text(text, encoding="utf-8")
    if pngs:
        with tempfile.TemporaryDirectory() as tmp:
            _figure_pngs(fig_dir, Path(tmp))
    return numbers
