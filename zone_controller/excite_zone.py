"""A zone driven by an identification experiment (the scenario's ``[excitation]``), as a controller.

It offers the lockstep the :class:`~zone_controller.controller.ZoneController` interface, so the
experiment runs in process (``zonempc identify --in-process``) or one process per zone over Zenoh (the
default) exactly like a controlled run. The supply air of step k is entry ``k mod n`` of a sequence
computed once (``zone_controller.excitation``; seed ``seed + zone index``, so every process computes
the same), within the zone's supply-air limits and, if it has one, its rate limit |ΔTu| per step. Its
published plan is its temperature held (it has no model).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.scenario.experiment import Excitation
from building.wire.messages import NO_RUN, Command
from zone_controller.controller import NeighbourPlan
from zone_controller.excitation import excitation

__all__ = ["ExcitationZone", "excitation_sequence"]


def excitation_sequence(e: Excitation, cs: ControllerSettings, zone_index: int, n_steps: int) -> np.ndarray:
    """The supply air (n_steps,) of zone ``zone_index`` with settings ``cs`` under experiment ``e``."""
    seq = excitation(
        n_steps,
        [cs.t_supply_min_c],
        [cs.t_supply_max_c],
        kind=e.kind,
        amplitude_c=e.amplitude_c,
        clock_steps=e.clock_steps,
        seed=e.seed + zone_index,
    )[:, 0]
    if cs.dt_supply_max_c is not None:  # the rate limit, in order
        for k in range(1, n_steps):
            seq[k] = seq[k - 1] + np.clip(seq[k] - seq[k - 1], -cs.dt_supply_max_c, cs.dt_supply_max_c)
    return seq


class ExcitationZone:
    """Applies the experiment's supply air; see the module docstring."""

    def __init__(self, zone: str, scn: Scenario, settings: ControllerSettings | None = None) -> None:
        assert scn.excitation is not None
        i = scn.zone_index(zone)
        self.zone = zone
        self.settings = settings or scn.zones[i].controller
        self.neighbours = scn.neighbours(zone)
        self.n_pred = self.settings.n_pred
        self.seq = excitation_sequence(scn.excitation, self.settings, i, max(scn.n_steps, 1))
        self.k = -1
        self.t_room_c = float("nan")
        self._busy_s = 0.0

    def begin(
        self, k: int, t_s: float, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray
    ) -> None:
        self._t0 = time.perf_counter()
        self.k = k
        self.t_room_c = float(t_room_c)

    def replay(
        self,
        k: int,
        t_s: float,
        t_room_c: float,
        t_nb_c: np.ndarray,
        t_out_forecast_c: np.ndarray,
        v_applied: float,
        t_supply_c: float | None = None,
    ) -> None:
        self.begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        return NeighbourPlan(self.k, self.t_room_c, np.full(self.n_pred, self.t_room_c))

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        cs = self.settings
        u = float(self.seq[self.k % self.seq.size])
        return Command(
            run=NO_RUN,
            zone=self.zone,
            k=self.k,
            t_supply_c=u,
            v=u,
            mode="excite",
            shift=0,
            qp_status="none",
            v_min=float(cs.t_supply_min_c),
            v_max=float(cs.t_supply_max_c),
            active=0,
            stale=0,
            compute_s=float(time.perf_counter() - self._t0),
        )
