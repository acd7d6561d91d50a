"""The scenario domain: what a building is and what happens to it.

``spec`` (the scenario file: zones, walls, controller settings; parsing and validation), ``profiles``
(scalar functions of time), ``weather`` (EPW files), ``series`` (the profiles sampled on the step grid),
``thermal`` (the thermal network the physics implies). No
module here knows about the wire or the transport.

The package re-exports ``spec``'s names: ``from building.scenario import Scenario, load_scenario``.
"""

from building.scenario.spec import (
    DEFAULT_SCENARIO,
    Boundary,
    ControllerSettings,
    Facade,
    Mass,
    OutdoorStep,
    Physics,
    Profile,
    Scenario,
    Wall,
    Window,
    Zone,
    builtin_names,
    builtin_text,
    controller_problem,
    load_scenario,
    parse_scenario,
)

__all__ = [
    "DEFAULT_SCENARIO",
    "Boundary",
    "ControllerSettings",
    "Facade",
    "Mass",
    "OutdoorStep",
    "Physics",
    "Profile",
    "Scenario",
    "Wall",
    "Window",
    "Zone",
    "builtin_names",
    "builtin_text",
    "controller_problem",
    "load_scenario",
    "parse_scenario",
]
