"""Build the controller of one zone from its settings (``kind``): GPC (ZoneLogic) or the PID baseline.

Used by the in-process simulation and by the zone node alike; both drive it as a
:class:`~zone_controller.controller.ZoneController`.
"""

from __future__ import annotations

from building.scenario import ControllerSettings, Scenario
from building.scenario.thermal import ThermalNetwork
from zone_controller.controller import ZoneController
from zone_controller.pid_zone import PidZone
from zone_controller.zone import ZoneLogic

__all__ = ["ZoneController", "make_zone_controller"]


def make_zone_controller(
    zone: str, scn: Scenario, settings: ControllerSettings | None = None, *, net: ThermalNetwork | None = None
) -> ZoneController:
    """The zone's controller, reading the zone's schedules at each step's time (any step);
    ``settings`` overrides the scenario's (``compare`` uses this); ``net``: the scenario's thermal
    network when the caller has it (one building, many zones: built once, not per zone). A scenario
    with an ``[excitation]`` table gives every zone the experiment's supply air instead."""
    if scn.excitation is not None:  # an identification experiment (zonempc identify)
        from zone_controller.excite_zone import ExcitationZone

        return ExcitationZone(zone, scn, settings)
    cs = settings or scn.zones[scn.zone_index(zone)].controller
    if cs.kind == "pid":
        return PidZone.from_scenario(zone, scn, cs, net=net)
    if cs.kind == "gpc":
        return ZoneLogic.from_scenario(zone, scn, cs, net=net)
    raise ValueError(f"zone {zone!r}: unknown controller kind {cs.kind!r} (gpc, pid)")
