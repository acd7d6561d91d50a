"""What integrates the building between two steps: the plant's engine.

``Lockstep`` (and through it ``zonempc simulate`` and the plant node) drives an ``Engine``:

- ``observe(k)`` → ``(t_room_c (n_zones,), t_out_c, t_out_forecast_c (n_forecast,))``: the room
  temperatures at t_k, the outdoor temperature held over [t_k, t_k+1), and what ``State(k)`` sends as
  the forecast;
- ``apply(k, t_supply_c (n_zones,))``: the supply air held over [t_k, t_k+1); the engine advances to
  t_k+1;
- ``finish()`` → the engine's statistics for ``plant.json`` (and frees what it holds).

Two engines: ``ModelEngine``, the coupled first-order model of the scenario (``plant_sim.thermal``,
weather and gains from the compiled series), and ``plant_sim.energyplus.engine.EnergyPlusEngine``, a
building simulated by EnergyPlus (scenario ``[plant] engine = "energyplus"``). ``make_engine`` picks
the scenario's. Shapes: per-zone vectors are (n_zones,) in scenario order.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from building.scenario import Scenario
from building.scenario.series import Series, forecast_window
from building.scenario.thermal import network_from_scenario
from plant_sim.errors import EngineError
from plant_sim.thermal import CoupledPlant

__all__ = ["Engine", "EngineError", "ModelEngine", "make_engine"]


class Engine(Protocol):
    def observe(self, k: int) -> tuple[np.ndarray, float, np.ndarray]: ...

    def apply(self, k: int, t_supply_c: np.ndarray) -> None: ...

    def finish(self) -> dict[str, Any]: ...


class ModelEngine:
    """The scenario's own coupled model (eq. 2), exact ZOH over each step."""

    def __init__(self, scn: Scenario, series: Series, n_forecast: int) -> None:
        self.scn = scn
        self.series = series
        self.n_forecast = n_forecast
        self.plant = CoupledPlant(
            network_from_scenario(scn),
            scn.dt_s,
            np.array([z.t_init_c for z in scn.zones]),
            np.array([z.mass.t_init_c for z in scn.zones if z.mass is not None]),
        )

    def observe(self, k: int) -> tuple[np.ndarray, float, np.ndarray]:
        s = self.series
        return (
            self.plant.t_room_c.copy(),
            float(s.t_out_c[k]),
            forecast_window(s, self.scn, k, self.n_forecast),
        )

    def apply(self, k: int, t_supply_c: np.ndarray) -> None:
        s = self.series
        self.plant.step(t_supply_c, float(s.t_out_c[k]), s.gains_w[k], s.facade_ua_w_per_k[k])

    def finish(self) -> dict[str, Any]:
        return {"engine": "model"}


def make_engine(scn: Scenario, series: Series, n_forecast: int, n_steps: int) -> Engine:
    """The engine of ``scn`` (``[plant] engine``), started. Raises ``EngineError``."""
    if scn.plant_engine == "model":
        return ModelEngine(scn, series, n_forecast)
    from plant_sim.energyplus.engine import from_scenario

    eng = from_scenario(scn, n_steps, n_forecast)
    try:
        eng.start()
    except EngineError as exc:
        raise EngineError(f"{scn.source}: {exc}") from None
    return eng
