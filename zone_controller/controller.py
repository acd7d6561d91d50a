"""What every zone controller offers the lockstep: the ``ZoneController`` protocol.

``orchestrator.simulate`` and the zone node (``zone_controller.node``) drive a controller through this
interface alone, per step k (design.md, "One step over Zenoh"):

1. ``begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)`` with the plant's state of step k at time
   ``t_s`` (the time its schedules are read at: docs/protocol.md, ``State.t_s``);
2. ``plan(nb_plans_prev)`` with the neighbours' plans of k−1: this zone's plan of step k;
3. ``command(nb_plans)`` with the neighbours' plans of step k: the supply air of step k.

``replay`` re-enters a past step from the plant's history without solving (a restarted zone node).
Implemented by :class:`~zone_controller.zone.ZoneLogic` (GPC), :class:`~zone_controller.pid_zone.PidZone`
(the PID baseline) and :class:`~orchestrator.central.CentralZone` (one zone's face of the centralised
MPC). Each is built from its own inputs; the first two also by ``from_scenario``.

Shapes: ``t_nb_c`` (n_nb,) in ``neighbours`` order; ``t_out_forecast_c`` T0(k … k+n_pred−1) (≥ n_pred,).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from building.wire.messages import Command

__all__ = ["NeighbourPlan", "ZoneController"]


@dataclass(slots=True)  # not frozen: built several times per step, and __init__ of a frozen one is slow
class NeighbourPlan:
    """A zone's plan of step k: y(k) and ŷ(k+1 … k+n_pred) (n_pred,). Treat as immutable.

    ``t_pred_c`` is an array, or the tuple of floats a decoded ``Plan`` carries (the zone node stores
    it as received: one conversion less per plan on the lockstep path).
    """

    k: int
    t_room_c: float
    t_pred_c: np.ndarray | tuple[float, ...]


@runtime_checkable
class ZoneController(Protocol):
    """One zone's controller in the lockstep (see the module docstring for the call order).

    Attributes
    ----------
    zone : str                    the zone it controls
    neighbours : tuple of str     the zones whose plans it reads, (n_nb,)
    n_pred : int                  the length of its plans' ``t_pred_c`` [steps]
    """

    zone: str
    neighbours: tuple[str, ...]
    n_pred: int

    def begin(
        self, k: int, t_s: float, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray
    ) -> None:
        """Take the plant's state of step k at time ``t_s``: the own and the neighbours'
        temperatures, T0(k …). The schedules of the step are read at ``t_s + j·dt_s``."""
        ...

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        """This zone's plan of step k, from the neighbours' plans of k−1 (None: not heard of)."""
        ...

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        """The command of step k, from the neighbours' plans of step k; closes the step."""
        ...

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
        """Re-enter step k (at time ``t_s``) from the plant's history without solving: ``v_applied``
        is the command's ``v`` (the model input), ``t_supply_c`` the supply air applied."""
        ...
