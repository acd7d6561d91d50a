"""The plant's side of the lockstep, one definition for ``zonempc simulate`` and the plant node.

Per step k (docs/protocol.md, "One step"):

1. ``open()`` returns what ``State(k)`` carries: the room temperatures at t_k and the outdoor forecast
   over the longest horizon;
2. the zones answer with their ``Command(k)``s (in memory, or over the bus);
3. ``close(commands)`` applies them over [t_k, t_k+1): a zone without a command of step k keeps its
   last one (failsafe; never commanded: neutral supply air, Tu = T), clips a supply-air temperature
   outside the zone's limits (``t_supply_min_c`` … ``t_supply_max_c``, beyond ``CLIP_TOL_C``) to the
   limit and marks it (``clipped``), and the engine advances the building to t_k+1
   (``plant_sim.engine``: the coupled model, or EnergyPlus);
4. ``record()`` stores the closed step in the ``Recorder`` (the plant node calls it after the next
   ``State`` is out, keeping the bookkeeping off the lockstep's critical path; ``simulate`` right away).

Pure with the model engine: no clock, no bus, no threads (EnergyPlus runs in a worker process).
Shapes: per-zone vectors are (n_zones,) in scenario order.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any, Final

import msgspec
import numpy as np

from building.scenario import Scenario
from building.scenario.series import Series, compile_series, horizon_extra
from building.wire.messages import NO_RUN, Command
from plant_sim.engine import Engine, make_engine
from plant_sim.timeseries import Recorder

__all__ = ["CLIP_TOL_C", "Lockstep"]

_replace = msgspec.structs.replace

CLIP_TOL_C: Final = 1e-6
"""How far [K] a command's supply-air temperature may lie outside its zone's limits (a solver's
round-off) before the plant clips it to the limit and records the step as clipped."""


class Lockstep:
    """The plant's part of every step of one run of ``scn``.

    Parameters
    ----------
    scn : Scenario
    n_steps : int, optional
        Steps of the run (default ``scn.n_steps``).
    series : Series, optional
        The compiled schedules (default ``compile_series(scn, horizon_extra(scn))``; ``simulate``
        passes one compiled for longer horizons when controllers are overridden).
    n_forecast : int, optional
        Forecast length of each State (default: the longest horizon of the scenario's zones).
    log : logging.Logger, optional
        Where a zone's entering and leaving the failsafe is logged.
    engine : Engine, optional
        What integrates the building (default ``make_engine``: the scenario's ``[plant] engine``);
        raises ``plant_sim.engine.EngineError`` when it cannot start.
    """

    def __init__(
        self,
        scn: Scenario,
        *,
        n_steps: int | None = None,
        series: Series | None = None,
        n_forecast: int | None = None,
        log: logging.Logger | None = None,
        engine: Engine | None = None,
    ) -> None:
        self.scn = scn
        self.names = scn.zone_names
        self.n_steps = scn.n_steps if n_steps is None else n_steps
        self.series = series if series is not None else compile_series(scn, horizon_extra(scn))
        self.n_forecast = n_forecast or max(z.controller.n_pred for z in scn.zones)
        self.engine = engine or make_engine(scn, self.series, self.n_forecast, self.n_steps)
        self.engine_stats: dict[str, Any] = {}
        self.t_out_c = np.full(self.n_steps, np.nan)  # the outdoor temperature held over each step
        self.rec = Recorder(self.names, self.n_steps, scn.dt_s)
        self.forecasts = np.full((self.n_steps, self.n_forecast), np.nan)  # what each State(k) sent
        self.log = log or logging.getLogger("plant")
        nz = len(self.names)
        self.k = 0  # the next step to open
        self.last_cmd: list[Command | None] = [None] * nz
        self.failsafe_steps = dict.fromkeys(self.names, 0)
        self.clipped_steps = dict.fromkeys(self.names, 0)  # commands clipped to the supply limits
        cs = [z.controller for z in scn.zones]
        self.tu_min_c = [c.t_supply_min_c for c in cs]
        self.tu_max_c = [c.t_supply_max_c for c in cs]
        self.in_failsafe = dict.fromkeys(self.names, False)
        self._t_supply = np.empty(nz)
        self._t_room = np.array([z.t_init_c for z in scn.zones], dtype=float)
        self._closed: tuple[int, np.ndarray, list[Command], list[bool], list[bool], list[int]] | None = None

    @property
    def done(self) -> bool:
        """Every step of the run is closed."""
        return self.k >= self.n_steps

    def open(self) -> tuple[int, np.ndarray, np.ndarray]:
        """Open the next step: ``(k, t_room_c (n_zones,), t_out_forecast_c (n_forecast,))``."""
        k = self.k
        if k >= self.n_steps:
            raise IndexError(f"the run has {self.n_steps} steps; step {k} cannot be opened")
        self._t_room, self.t_out_c[k], fc = self.engine.observe(k)
        self.forecasts[k] = fc
        return k, self._t_room, fc

    def close(
        self,
        commands: Mapping[str, Command],
        required: frozenset[str] | set[str] = frozenset(),
        rejected: Mapping[str, int] | None = None,
    ) -> None:
        """Apply the open step's commands (by zone; a missing one: the zone's last, failsafe), integrate.

        ``required``: the zones that were expected to answer (for the log: "missed the deadline"
        rather than "is not alive"). ``rejected``: messages of each zone the plant refused during the
        step (recorded in the ``rejected`` column). A supply-air temperature outside the zone's
        limits is clipped to the limit (recorded: ``clipped``; counted in ``clipped_steps``; the first
        one of a zone logged as a warning).
        """
        k = self.k
        t_room, t_supply = self._t_room, self._t_supply
        applied: list[Command] = []
        held: list[bool] = []
        clipped: list[bool] = []
        n_rejected = [0 if rejected is None else rejected.get(z, 0) for z in self.names]
        for zi, z in enumerate(self.names):
            c = commands.get(z)
            clip = False
            if c is not None:
                tu = c.t_supply_c
                lo, hi = self.tu_min_c[zi], self.tu_max_c[zi]
                if not lo - CLIP_TOL_C <= tu <= hi + CLIP_TOL_C:
                    clip = True
                    c = _replace(c, t_supply_c=min(max(tu, lo), hi))
                    self.clipped_steps[z] += 1
                    if self.clipped_steps[z] == 1:
                        self.log.warning(
                            "zone %s commanded Tu = %.6g °C at step %d, outside its limits %g … %g °C:"
                            " clipped (further clipped steps are only counted)", z, tu, k, lo, hi,
                        )  # fmt: skip
                self.last_cmd[zi] = c
                if self.in_failsafe[z]:
                    self.log.info("zone %s back at step %d (mode %s)", z, k, c.mode)
                    self.in_failsafe[z] = False
                applied.append(c)
                held.append(False)
                clipped.append(clip)
                t_supply[zi] = c.t_supply_c
                continue
            self.failsafe_steps[z] += 1
            if not self.in_failsafe[z]:
                why = "missed the deadline" if z in required else "is not alive"
                self.log.warning("zone %s %s at step %d: holding its last command (failsafe)", z, why, k)
                self.in_failsafe[z] = True
            last = self.last_cmd[zi]
            t = float(t_room[zi])
            if last is None:  # never commanded: neutral supply air (no heat into the room)
                c = Command(NO_RUN, z, k, t, t, "failsafe", 0, "held", t, t, 0, 0, 0.0)
            else:
                c = _replace(last, k=k, mode="failsafe", qp_status="held", compute_s=0.0)
            applied.append(c)
            held.append(True)
            clipped.append(False)
            t_supply[zi] = c.t_supply_c
        self.engine.apply(k, t_supply)
        self._closed = (k, t_room, applied, held, clipped, n_rejected)
        self.k = k + 1

    def record(self) -> None:
        """Record the step closed last (once)."""
        if self._closed is None:
            return
        k, t_room, applied, held, clipped, rejected = self._closed
        self._closed = None
        s = self.series
        self.rec.record_step(
            k, float(self.t_out_c[k]), t_room.tolist(), s.setpoint_c[k].tolist(), s.occupancy[k].tolist(),
            applied, held, clipped, rejected,
        )  # fmt: skip

    def finish(self) -> dict[str, Any]:
        """End the engine's run (EnergyPlus: its worker process); return its statistics (kept in
        ``engine_stats``)."""
        if not self.engine_stats:
            self.engine_stats = self.engine.finish()
        return self.engine_stats
