"""Excitation signals for identification experiments: random binary and multisine supply air per zone.

Pure numpy. Every signal stays within ``[lo, hi]`` of its zone (the supply-air limits, or a band around a
centre), is held over each step (ZOH, like every input of the plant) and is reproducible from its seed.

- **random binary**: at each clock tick (every ``clock_steps`` steps) the level switches between
  ``centre ± amplitude`` with probability 1/2, so dwell times are geometric with mean
  ``2 · clock_steps``: a flat spectrum up to about 1/(2 clock period), with power down to the slow
  modes of a building's mass.
- **multisine**: a sum of ``n_sines`` sinusoids with log-spaced periods between ``2 · clock_steps`` steps
  and the record's length, random phases, scaled so its peak is ``amplitude``.

Each zone gets its own seed (``seed + zone index``), so the zones' inputs are uncorrelated: the
identification can tell a zone's own supply air from its neighbours'.

Shapes: ``(n_steps, n_zones)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["KINDS", "excitation"]

KINDS = ("rbs", "multisine")


def _rbs(n_steps: int, clock_steps: int, rng: np.random.Generator) -> np.ndarray:
    n_ticks = -(-n_steps // clock_steps)
    flips = rng.random(n_ticks) < 0.5
    flips[0] = False
    level = np.where(np.cumsum(flips) % 2 == 0, 1.0, -1.0) * (1.0 if rng.random() < 0.5 else -1.0)
    return np.repeat(level, clock_steps)[:n_steps]


def _multisine(n_steps: int, clock_steps: int, rng: np.random.Generator, n_sines: int = 12) -> np.ndarray:
    k = np.arange(n_steps)
    periods = np.geomspace(max(2.0 * clock_steps, 2.0), max(float(n_steps), 4.0 * clock_steps), n_sines)
    x: np.ndarray = np.sum(
        np.sin(2 * np.pi * k[:, None] / periods + rng.uniform(0, 2 * np.pi, n_sines)), axis=1
    )
    out: np.ndarray = x / np.max(np.abs(x))
    return out


def excitation(
    n_steps: int,
    lo_c: Sequence[float],
    hi_c: Sequence[float],
    *,
    kind: str = "rbs",
    amplitude_c: float | None = None,
    centre_c: Sequence[float] | None = None,
    clock_steps: int = 6,
    seed: int = 0,
) -> np.ndarray:
    """Supply-air sequences (n_steps, n_zones) within ``[lo_c, hi_c]`` per zone.

    ``centre_c`` (n_zones,) defaults to the middle of each zone's range, ``amplitude_c`` to half its
    width; the signal is ``centre ± amplitude`` (multisine: peak ``amplitude``), clipped to the range.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown excitation kind {kind!r} (kinds: {', '.join(KINDS)})")
    if clock_steps < 1:
        raise ValueError(f"clock_steps must be >= 1, got {clock_steps}")
    lo = np.asarray(lo_c, dtype=float)
    hi = np.asarray(hi_c, dtype=float)
    if lo.shape != hi.shape or np.any(lo >= hi):
        raise ValueError("need lo_c < hi_c for every zone")
    centre = (lo + hi) / 2 if centre_c is None else np.asarray(centre_c, dtype=float)
    amp = (hi - lo) / 2 if amplitude_c is None else np.full(lo.shape, float(amplitude_c))
    if np.any(amp <= 0):
        raise ValueError(f"amplitude_c must be > 0, got {amplitude_c}")
    out = np.empty((n_steps, lo.size))
    for i in range(lo.size):
        rng = np.random.default_rng(seed + i)
        x = _rbs(n_steps, clock_steps, rng) if kind == "rbs" else _multisine(n_steps, clock_steps, rng)
        out[:, i] = np.clip(centre[i] + amp[i] * x, lo[i], hi[i])
    return out
