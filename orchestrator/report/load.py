"""Reading a run directory back for the report: :class:`RunData`, :func:`load_run`, :class:`ReportError`.

A run directory (``orchestrator.results``) holds ``timeseries.csv``, ``kpis.json``, ``run.json`` and,
when the scenario had TOML text, ``scenario.toml``; an optional ``plans.npz`` holds predicted
trajectories at chosen steps (``k`` (m,), ``zone`` (m,), ``t_pred_c`` (m, n_pred), optionally
``t_pred_cand_c`` (m, n_pred, n_cand) and ``shift`` (m,)). Shapes: time series are (n_steps,), per-zone
fields (n_steps, n_zones) as in ``plant_sim.timeseries``.

No plotting here (no matplotlib import): ``figures`` draws from a :class:`RunData`, ``html`` writes the
page.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from building.errors import ScenarioError
from building.scenario import Scenario, parse_scenario
from plant_sim.timeseries import INT_FIELDS, read_csv

__all__ = ["ReportError", "RunData", "load_run", "read_json", "supply_limits"]


class ReportError(RuntimeError):
    """A run or compare directory cannot be reported on (a file is missing or unreadable)."""


@dataclass
class RunData:
    """One run directory, read back.

    Attributes
    ----------
    path : Path
    zones : tuple of str, (nz,)
    dt_s : float
    t_h : (n,) ndarray          sample times [h]
    t_out_c : (n,) ndarray
    num : dict of str to (n, nz) ndarray   numeric fields; integer fields recorded as NaN read as NaN
    text : dict of str to (n, nz) ndarray  ``mode`` and ``qp_status`` (str)
    kpis, meta : dict           kpis.json, run.json
    scenario : Scenario or None parsed scenario.toml (None when absent or unparsable, see ``notes``)
    plans : dict of str to ndarray or None  plans.npz
    notes : list of str         what could not be shown, for the report
    """

    path: Path
    zones: tuple[str, ...]
    dt_s: float
    t_h: np.ndarray
    t_out_c: np.ndarray
    num: dict[str, np.ndarray]
    text: dict[str, np.ndarray]
    kpis: dict[str, Any]
    meta: dict[str, Any]
    scenario: Scenario | None = None
    plans: dict[str, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return int(self.t_h.shape[0])

    @property
    def t_end_h(self) -> float:
        """End of the last step [h] (the last command is held over [t_{n-1}, t_{n-1} + dt))."""
        return float(self.t_h[-1]) + self.dt_s / 3600.0

    def col(self, name: str, zi: int) -> np.ndarray:
        return self.num[name][:, zi]


def _require(path: Path) -> Path:
    if not path.is_file():
        raise ReportError(f"{path.name} missing in {path.parent} (expected {path})")
    return path


def read_json(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` (kpis.json, run.json, comparison.json); ReportError naming the file."""
    try:
        data = json.loads(_require(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReportError(f"{path}: cannot read JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _read_plans(path: Path, zones: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            plans = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read plans: {exc}") from exc
    for key in ("k", "zone", "t_pred_c"):
        if key not in plans:
            raise ReportError(f"{path}: array {key!r} missing (has {sorted(plans)})")
    m = plans["k"].shape[0]
    pred = plans["t_pred_c"]
    if plans["zone"].shape != (m,) or pred.ndim != 2 or pred.shape[0] != m:
        raise ReportError(
            f"{path}: need k (m,), zone (m,), t_pred_c (m, n_pred); got {plans['k'].shape}, "
            f"{plans['zone'].shape}, {pred.shape}"
        )
    cand = plans.get("t_pred_cand_c")
    if cand is not None and (cand.ndim != 3 or cand.shape[:2] != pred.shape):
        raise ReportError(f"{path}: t_pred_cand_c must be (m, n_pred, n_cand), got {cand.shape}")
    if "shift" in plans and plans["shift"].shape != (m,):
        raise ReportError(f"{path}: shift must be (m,), got {plans['shift'].shape}")
    unknown = sorted({str(z) for z in plans["zone"]} - set(zones))
    if unknown:
        raise ReportError(f"{path}: unknown zones {unknown} (run zones: {', '.join(zones)})")
    return plans


def load_run(run_dir: Path) -> RunData:
    """Read a run directory (see the module docstring).

    Raises
    ------
    ReportError
        When ``timeseries.csv``, ``kpis.json`` or ``run.json`` is missing or unreadable, the time series
        is empty, or ``plans.npz`` is malformed. A missing or unparsable ``scenario.toml`` only drops
        the supply limits from the plots (noted in ``RunData.notes``).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(f"run directory {run_dir} does not exist")
    ts_path = _require(run_dir / "timeseries.csv")
    kpis = read_json(run_dir / "kpis.json")
    meta = read_json(run_dir / "run.json")
    try:
        zones, t_s, t_out_c, num, text = read_csv(ts_path)
    except (OSError, ValueError, KeyError, IndexError, StopIteration) as exc:
        raise ReportError(f"{ts_path}: cannot read time series: {exc!r}") from exc
    if t_s.shape[0] == 0 or not zones:
        raise ReportError(f"{ts_path}: no rows (or no zones) recorded")
    for name in INT_FIELDS:  # files of before schema 3 wrote a missing integer as -1 (a shift can be -1)
        if name != "shift":
            num[name] = np.where(num[name] < 0, np.nan, num[name])
    dt_s = float(meta.get("dt_s") or (t_s[1] - t_s[0] if t_s.shape[0] > 1 else 1.0))
    run = RunData(
        path=run_dir,
        zones=zones,
        dt_s=dt_s,
        t_h=t_s / 3600.0,
        t_out_c=t_out_c,
        num=num,
        text={k: np.array(v, dtype=str).reshape(t_s.shape[0], len(zones)) for k, v in text.items()},
        kpis=kpis,
        meta=meta,
    )
    scn_path = run_dir / "scenario.toml"
    if scn_path.is_file():
        try:
            toml = scn_path.read_text(encoding="utf-8")
            run.scenario = parse_scenario(toml, str(scn_path), weather=False)  # the CSV has t_out_c
        except (OSError, UnicodeDecodeError, ScenarioError) as exc:
            run.notes.append(f"scenario.toml not used (supply limits not drawn): {exc}")
    else:
        run.notes.append("no scenario.toml: supply limits not drawn")
    plans_path = run_dir / "plans.npz"
    if plans_path.is_file():
        run.plans = _read_plans(plans_path, zones)
    return run


def supply_limits(run: RunData) -> dict[str, tuple[float, float]]:
    """Zone → (t_supply_min_c, t_supply_max_c) from the scenario (zone overrides applied)."""
    if run.scenario is None:
        return {}
    return {
        z.name: (z.controller.t_supply_min_c, z.controller.t_supply_max_c)
        for z in run.scenario.zones
        if z.name in run.zones
    }
