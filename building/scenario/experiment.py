"""The ``[excitation]`` table: an identification experiment instead of the zones' controllers.

``zonempc identify`` appends it to a scenario: every zone then applies a random-binary or multisine
supply-air sequence within its limits (``zone_controller.excite_zone``), through the same runtime as
any run (in process or one process per zone over Zenoh). docs/scenario-format.md, "[excitation]".
"""

from __future__ import annotations

from dataclasses import dataclass

from building.errors import ScenarioError

__all__ = ["EXCITATION_KEYS", "EXCITATION_KINDS", "Excitation", "excitation_toml", "parse_excitation"]

EXCITATION_KINDS = ("rbs", "multisine")
EXCITATION_KEYS = ("kind", "amplitude_c", "clock_steps", "seed")
CLOCK_MAX = 10_000
SEED_MAX = 2**31 - 1


@dataclass(frozen=True, slots=True)
class Excitation:
    """The experiment: every zone's supply air is ``centre ± amplitude`` (centre: the middle of the
    zone's supply-air limits; amplitude: ``amplitude_c``, default half their width), switching at clock
    ticks (``rbs``) or a multisine; zone i uses seed ``seed + i``."""

    kind: str = "rbs"
    amplitude_c: float | None = None
    clock_steps: int = 6
    seed: int = 0


def parse_excitation(source: str, data: object) -> Excitation:
    """Validate an ``[excitation]`` table; ScenarioError (one line: source, field, problem)."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: excitation: expected a table, got {type(data).__name__}")
    for key in data:
        if key not in EXCITATION_KEYS:
            raise ScenarioError(
                f"{source}: excitation.{key}: unknown key {key!r} (allowed: {', '.join(EXCITATION_KEYS)})"
            )
    kind = data.get("kind", "rbs")
    if kind not in EXCITATION_KINDS:
        raise ScenarioError(
            f"{source}: excitation.kind: unknown value {kind!r} (one of: {', '.join(EXCITATION_KINDS)})"
        )
    amp = data.get("amplitude_c")
    if amp is not None and (isinstance(amp, bool) or not isinstance(amp, int | float) or not 0 < amp <= 70):
        raise ScenarioError(f"{source}: excitation.amplitude_c: must be a number in (0, 70] K, got {amp!r}")
    clock = data.get("clock_steps", 6)
    if isinstance(clock, bool) or not isinstance(clock, int) or not 1 <= clock <= CLOCK_MAX:
        raise ScenarioError(
            f"{source}: excitation.clock_steps: must be an integer in 1 … {CLOCK_MAX}, got {clock!r}"
        )
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= SEED_MAX:
        raise ScenarioError(f"{source}: excitation.seed: must be an integer in 0 … {SEED_MAX}, got {seed!r}")
    return Excitation(str(kind), None if amp is None else float(amp), clock, seed)


def excitation_toml(e: Excitation) -> str:
    """The ``[excitation]`` table of ``e`` as TOML text."""
    lines = ["[excitation]", f'kind = "{e.kind}"']
    if e.amplitude_c is not None:
        lines.append(f"amplitude_c = {e.amplitude_c!r}")
    lines += [f"clock_steps = {e.clock_steps}", f"seed = {e.seed}", ""]
    return "\n".join(lines)
