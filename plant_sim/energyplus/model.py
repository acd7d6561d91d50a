"""The EnergyPlus model edit: a reference building's packaged HVAC replaced by the paper's actuator.

Pure (a dict in, a dict out; no EnergyPlus call): ``edit_model`` takes the epJSON of a reference
building (converted from the wheel's IDF at run time, ``engine.convert_idf``) and returns the model the
plant runs:

- only the building's fabric, internal gains, schedules and site are kept (``KEEP``): the packaged
  air loops, plant loops, sizing, design days, thermostats, outputs and tariffs go;
- one ``ZoneHVAC:IdealLoadsAirSystem`` per controlled zone (100 % recirculation: no outdoor air, no
  limits, no humidity control), whose supply temperature and mass flow the plant sets through the API
  actuators ``"Ideal Loads Air System"`` / ``"Air Temperature"`` and ``"Air Mass Flow Rate"``;
- ``Timestep`` from the scenario's ``dt_s`` (it must divide an hour), one ``RunPeriod`` from the
  calendar's start date over the scenario's days, weather run periods only (no sizing), and neither
  daylight saving nor special days: the model's schedules run on standard time and on the weekday
  rules, so a step's scenario time is ``k · dt_s`` (docs/energyplus.md).

Also here: ``zone_geometry`` (volumes, floor areas and the U·A of the surfaces between zones, from the
vertices and the constructions' layers), for the first-order zone models of the built-in scenario.
"""

from __future__ import annotations

import copy
import datetime as _dt
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

__all__ = [
    "ACTUATOR_COMPONENT",
    "KEEP",
    "ModelError",
    "SurfaceLink",
    "WeekdaySetpoint",
    "ZoneGeometry",
    "add_ideal_thermostat",
    "building_zones",
    "edit_model",
    "ideal_loads_name",
    "zone_geometry",
]

ACTUATOR_COMPONENT: Final = "Ideal Loads Air System"
"""The API actuators' component type (control types ``Air Temperature``, ``Air Mass Flow Rate``)."""

KEEP: Final[frozenset[str]] = frozenset(
    {
        "Version",
        "Building",
        "GlobalGeometryRules",
        "HeatBalanceAlgorithm",
        "ZoneAirHeatBalanceAlgorithm",
        "SurfaceConvectionAlgorithm:Inside",
        "SurfaceConvectionAlgorithm:Outside",
        "ShadowCalculation",
        "ConvergenceLimits",
        "Site:Location",
        "Site:GroundTemperature:BuildingSurface",
        "Site:WaterMainsTemperature",
        "Zone",
        "BuildingSurface:Detailed",
        "FenestrationSurface:Detailed",
        "InternalMass",
        "Construction",
        "Material",
        "Material:NoMass",
        "WindowMaterial:SimpleGlazingSystem",
        "ScheduleTypeLimits",
        "Schedule:Compact",
        "People",
        "Lights",
        "ElectricEquipment",
        "ZoneInfiltration:DesignFlowRate",
    }
)
"""Object types kept from the reference building; every other one is removed."""


class ModelError(ValueError):
    """The model cannot be edited as asked (an unknown zone, a timestep that does not divide an hour)."""


def ideal_loads_name(zone: str) -> str:
    """The name of zone ``zone``'s ideal loads unit (the actuators' key)."""
    return f"{zone} Ideal Loads"


def building_zones(model: Mapping[str, Any]) -> tuple[str, ...]:
    """The building's zones that can be controlled: those with a floor area in the total (no attic)."""
    zones = model.get("Zone", {})
    return tuple(
        z for z, obj in zones.items() if str(obj.get("part_of_total_floor_area", "Yes")).lower() != "no"
    )


def _zone_key(model: Mapping[str, Any], zone: str) -> str:
    """The model's own spelling of ``zone`` (EnergyPlus names are case-insensitive)."""
    for z in model.get("Zone", {}):
        if z.lower() == zone.lower():
            return str(z)
    raise ModelError(f"zone {zone!r} is not in the building (its zones: {', '.join(building_zones(model))})")


def edit_model(
    model: Mapping[str, Any],
    zones: Sequence[str],
    *,
    dt_s: float,
    start: _dt.date,
    days: int,
) -> dict[str, Any]:
    """The reference model with ideal loads in ``zones`` (see the module docstring).

    Parameters
    ----------
    model : mapping
        The reference building's epJSON (not changed).
    zones : sequence of str
        The controlled zones (each a zone of ``building_zones(model)``, any case).
    dt_s : float
        The zone timestep [s]; ``3600 / dt_s`` must be an integer that EnergyPlus accepts (1 … 60).
    start : datetime.date
        The first day of the run period (its weekday comes from its year).
    days : int
        Days of the run period, ≥ 1.

    Raises
    ------
    ModelError
        for a zone that is not a controllable zone of the building (the message lists them), a
        timestep that does not divide an hour, or ``days < 1``.
    """
    per_hour = 3600.0 / dt_s
    if not (per_hour.is_integer() and 1 <= per_hour <= 60 and 60 % int(per_hour) == 0):
        raise ModelError(
            f"dt_s = {dt_s:g} s: EnergyPlus needs a timestep that divides an hour evenly"
            " (600 s or 300 s, for instance)"
        )
    if days < 1:
        raise ModelError(f"the run period needs at least one day, got {days}")
    keys = [_zone_key(model, z) for z in zones]
    controllable = {z.lower() for z in building_zones(model)}
    for z in keys:
        if z.lower() not in controllable:
            raise ModelError(
                f"zone {z!r} has no floor area in the building's total (an attic?); controllable zones:"
                f" {', '.join(building_zones(model))}"
            )
    out: dict[str, Any] = {t: copy.deepcopy(v) for t, v in model.items() if t in KEEP}
    end = start + _dt.timedelta(days=days - 1)
    out["Timestep"] = {"Timestep 1": {"number_of_timesteps_per_hour": int(per_hour)}}
    out["SimulationControl"] = {
        "SimulationControl 1": {
            "do_zone_sizing_calculation": "No",
            "do_system_sizing_calculation": "No",
            "do_plant_sizing_calculation": "No",
            "run_simulation_for_sizing_periods": "No",
            "run_simulation_for_weather_file_run_periods": "Yes",
            "do_hvac_sizing_simulation_for_sizing_periods": "No",
            "maximum_number_of_hvac_sizing_simulation_passes": 1,
        }
    }
    out["RunPeriod"] = {
        "zonempc": {
            "begin_month": start.month,
            "begin_day_of_month": start.day,
            "begin_year": start.year,
            "end_month": end.month,
            "end_day_of_month": end.day,
            "end_year": end.year,
            "use_weather_file_holidays_and_special_days": "No",
            "use_weather_file_daylight_saving_period": "No",
            "apply_weekend_holiday_rule": "No",
            "use_weather_file_rain_indicators": "Yes",
            "use_weather_file_snow_indicators": "Yes",
        }
    }
    conn: dict[str, Any] = {}
    eq_list: dict[str, Any] = {}
    ideal: dict[str, Any] = {}
    for z in keys:
        name = ideal_loads_name(z)
        conn[f"{z} Equipment Connections"] = {
            "zone_name": z,
            "zone_conditioning_equipment_list_name": f"{z} Equipment",
            "zone_air_inlet_node_or_nodelist_name": f"{z} Supply Inlet",
            "zone_air_node_name": f"{z} Air Node",
            "zone_return_air_node_or_nodelist_name": f"{z} Return Outlet",
        }
        eq_list[f"{z} Equipment"] = {
            "load_distribution_scheme": "SequentialLoad",
            "equipment": [
                {
                    "zone_equipment_object_type": "ZoneHVAC:IdealLoadsAirSystem",
                    "zone_equipment_name": name,
                    "zone_equipment_cooling_sequence": 1,
                    "zone_equipment_heating_or_no_load_sequence": 1,
                }
            ],
        }
        ideal[name] = {
            "zone_supply_air_node_name": f"{z} Supply Inlet",
            "zone_exhaust_air_node_name": "",
            "system_inlet_air_node_name": "",
            "heating_limit": "NoLimit",
            "cooling_limit": "NoLimit",
            "dehumidification_control_type": "None",
            "humidification_control_type": "None",
            "demand_controlled_ventilation_type": "None",
            "outdoor_air_economizer_type": "NoEconomizer",
            "heat_recovery_type": "None",
        }
        for obj in ideal.values():  # epJSON leaves out empty fields
            for f in [f for f, v in obj.items() if v == ""]:
                del obj[f]
    out["ZoneHVAC:EquipmentConnections"] = conn
    out["ZoneHVAC:EquipmentList"] = eq_list
    out["ZoneHVAC:IdealLoadsAirSystem"] = ideal
    return out


# ------------------------------------------------------------------------------------------ geometry


@dataclass(frozen=True)
class SurfaceLink:
    """The surfaces between two zones (both directions counted once): area [m²] and U·A [W/K]."""

    zones: tuple[str, str]
    area_m2: float
    ua_w_per_k: float


@dataclass(frozen=True)
class ZoneGeometry:
    """A zone's air volume [m³] and floor area [m²], from the vertices of its surfaces."""

    zone: str
    volume_m3: float
    floor_m2: float


def _polygon_area(vertices: Sequence[Mapping[str, float]]) -> float:
    """Area of a planar polygon in 3-D [m²] (half the norm of the sum of cross products)."""
    pts = [(v["vertex_x_coordinate"], v["vertex_y_coordinate"], v["vertex_z_coordinate"]) for v in vertices]
    sx = sy = sz = 0.0
    for (x1, y1, z1), (x2, y2, z2) in zip(pts, pts[1:] + pts[:1], strict=True):
        sx += y1 * z2 - z1 * y2
        sy += z1 * x2 - x1 * z2
        sz += x1 * y2 - y1 * x2
    return 0.5 * math.sqrt(sx * sx + sy * sy + sz * sz)


# film coefficients of an interior surface, ISO 6946 horizontal heat flow (R_si = 0.13 m² K/W each side)
R_FILM_INTERIOR_M2K_PER_W: Final = 0.13


def _u_value(model: Mapping[str, Any], construction: str) -> float:
    """U of a construction between two rooms [W/(m² K)]: its layers plus two interior films."""
    layers = model["Construction"][construction]
    r = 2 * R_FILM_INTERIOR_M2K_PER_W
    for key in ("outside_layer", *(f"layer_{i}" for i in range(2, 11))):
        name = layers.get(key)
        if name is None:
            continue
        mats = {k.lower(): v for k, v in model.get("Material", {}).items()}
        nomass = {k.lower(): v for k, v in model.get("Material:NoMass", {}).items()}
        if name.lower() in mats:
            m = mats[name.lower()]
            r += m["thickness"] / m["conductivity"]
        else:
            r += nomass[name.lower()]["thermal_resistance"]
    return 1.0 / r


def zone_geometry(model: Mapping[str, Any]) -> tuple[list[ZoneGeometry], list[SurfaceLink]]:
    """Every zone's volume and floor area, and the U·A between each pair of zones.

    The volume is the floor area times the zone's height (the span of its surfaces' z), which is exact
    for the prism-shaped storeys of the reference buildings (not for a pitched attic). A surface whose
    outside boundary is another zone's surface is counted once per pair.
    """
    surfs = model.get("BuildingSurface:Detailed", {})
    zone_of = {name.lower(): s["zone_name"] for name, s in surfs.items()}
    floors: dict[str, float] = {}
    z_lo: dict[str, float] = {}
    z_hi: dict[str, float] = {}
    links: dict[tuple[str, str], list[float]] = {}
    for name, s in surfs.items():
        z = s["zone_name"]
        verts = s["vertices"]
        area = _polygon_area(verts)
        zs = [v["vertex_z_coordinate"] for v in verts]
        z_lo[z] = min(z_lo.get(z, math.inf), *zs)
        z_hi[z] = max(z_hi.get(z, -math.inf), *zs)
        if s["surface_type"].lower() == "floor":
            floors[z] = floors.get(z, 0.0) + area
        if s.get("outside_boundary_condition", "").lower() == "surface":
            other = zone_of[s["outside_boundary_condition_object"].lower()]
            if other == z:
                continue
            pair = (min(z, other), max(z, other))
            if name.lower() < s["outside_boundary_condition_object"].lower():  # each pair of faces once
                acc = links.setdefault(pair, [0.0, 0.0])
                acc[0] += area
                acc[1] += area * _u_value(model, s["construction_name"])
    geo = [
        ZoneGeometry(z, floors.get(z, 0.0) * (z_hi.get(z, 0.0) - z_lo.get(z, 0.0)), floors.get(z, 0.0))
        for z in model["Zone"]
    ]
    return geo, [SurfaceLink(p, a, ua) for p, (a, ua) in sorted(links.items())]


# ------------------------------------------------------------------------------- ideal thermostat


@dataclass(frozen=True)
class WeekdaySetpoint:
    """A setpoint of ``in_c`` on weekdays from ``start_h`` to ``end_h``, ``out_c`` otherwise [°C]."""

    start_h: float
    end_h: float
    in_c: float
    out_c: float


def _until(h: float) -> str:
    hh, mm = divmod(round(h * 60), 60)
    return f"Until: {hh:02d}:{mm:02d}"


def _weekday_schedule(sp: WeekdaySetpoint) -> dict[str, Any]:
    """A ``Schedule:Compact`` of ``sp``."""
    fields: list[Any] = ["Through: 12/31", "For: Weekdays"]
    if sp.start_h > 0:
        fields += [_until(sp.start_h), sp.out_c]
    fields += [_until(sp.end_h), sp.in_c]
    if sp.end_h < 24:
        fields += ["Until: 24:00", sp.out_c]
    fields += ["For: AllOtherDays", "Until: 24:00", sp.out_c]
    return {"data": [{"field": f} for f in fields]}


def add_ideal_thermostat(
    model: dict[str, Any],
    zones: Sequence[str],
    heating: Sequence[WeekdaySetpoint],
    cooling_schedule: str | Sequence[WeekdaySetpoint],
) -> None:
    """Give each zone's ideal loads (``edit_model``'s) a dual-setpoint thermostat, in place: the
    reference the controllers are compared with (perfect tracking at the least energy: EnergyPlus's
    own "ideal thermostat"). ``heating[i]``: zone i's heating setpoint (a ``Schedule:Compact`` is made
    of it); ``cooling_schedule``: the name of a schedule of the model for every zone's cooling setpoint
    (the reference buildings' ``CLGSETP_SCH``), or each zone's cooling setpoint as ``heating``.

    Raises ModelError if the cooling schedule is not in the model.
    """
    scheds = model.setdefault("Schedule:Compact", {})
    cooling = None if isinstance(cooling_schedule, str) else list(cooling_schedule)
    if cooling is not None and len(cooling) != len(zones):
        raise ModelError(f"{len(cooling)} cooling setpoints for {len(zones)} zones")
    if cooling is None and cooling_schedule not in scheds:
        raise ModelError(f"no schedule {cooling_schedule!r} for the cooling setpoint in the model")
    scheds["zonempc dual setpoint control"] = {
        "data": [
            {"field": "Through: 12/31"},
            {"field": "For: AllDays"},
            {"field": "Until: 24:00"},
            {"field": 4},
        ]
    }
    thermostats: dict[str, Any] = {}
    duals: dict[str, Any] = {}
    for i, (z, sp) in enumerate(zip(zones, heating, strict=True)):
        z = _zone_key(model, z)
        scheds[f"{z} zonempc heating setpoint"] = _weekday_schedule(sp)
        cool_name = cooling_schedule if isinstance(cooling_schedule, str) else f"{z} zonempc cooling setpoint"
        if cooling is not None:
            scheds[cool_name] = _weekday_schedule(cooling[i])
        duals[f"{z} zonempc dual setpoint"] = {
            "heating_setpoint_temperature_schedule_name": f"{z} zonempc heating setpoint",
            "cooling_setpoint_temperature_schedule_name": cool_name,
        }
        thermostats[f"{z} zonempc thermostat"] = {
            "zone_or_zonelist_name": z,
            "control_type_schedule_name": "zonempc dual setpoint control",
            "control_1_object_type": "ThermostatSetpoint:DualSetpoint",
            "control_1_name": f"{z} zonempc dual setpoint",
        }
    model["ZoneControl:Thermostat"] = thermostats
    model["ThermostatSetpoint:DualSetpoint"] = duals
