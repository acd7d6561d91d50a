"""Build the controller of one zone from its settings (``kind``): GPC (ZoneLogic) or the PID baseline.

Used by the in-process simulation and by the zone node alike.
"""

from __future__ import annotations

import numpy as np

from building.scenario import ControllerSettings, Scenario
from zone_controller.pid_zone import PidZone
from zone_controller.zone import ZoneLogic

__all__ = ["ZoneController", "make_zone_controller"]

ZoneController = ZoneLogic | PidZone


def make_zone_controller(
    zone: str,
    scn: Scenario,
    setpoint_c: np.ndarray,
    occupancy: np.ndarray,
    settings: ControllerSettings | None = None,
) -> ZoneController:
    """The zone's controller; ``settings`` overrides the scenario's (``compare`` uses this)."""
    cs = settings or scn.zones[scn.zone_index(zone)].controller
    if cs.kind == "pid":
        return PidZone(zone, scn, setpoint_c, occupancy, cs)
    if cs.kind == "gpc":
        return ZoneLogic(zone, scn, setpoint_c, occupancy, cs)
    raise ValueError(f"zone {zone!r}: unknown controller kind {cs.kind!r} (gpc, pid)")
