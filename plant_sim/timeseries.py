"""The run's time series: a preallocated recorder, and its CSV form (written once at the end).

Both the in-process simulation and the plant node record with it, so a distributed run and a
``simulate`` run produce the same file. Rows are steps k (time t_k = k·dt_s, the state at t_k and the
command held over [t_k, t_k+1)); per-zone columns are named ``<zone>.<field>``.

The columns are derived from the wire's ``Command`` (building.wire.messages): the plant's own fields
(``PLANT_FIELDS``) then the command's body, numeric (``NUMERIC_BODY_FIELDS``) and text
(``TEXT_BODY_FIELDS``). A field added to ``Command`` is a new column with no edit here.

Shapes: numeric per-zone fields are (n_steps, n_zones); ``t_s``/``t_out_c`` are (n_steps,).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import msgspec
import numpy as np

from building.wire.messages import NUMERIC_BODY_FIELDS, TEXT_BODY_FIELDS, Command

__all__ = ["INT_FIELDS", "NUM_FIELDS", "PLANT_FIELDS", "STR_FIELDS", "Recorder", "read_csv"]

PLANT_FIELDS: Final[tuple[str, ...]] = ("t_room_c", "setpoint_c", "occupancy", "failsafe")
"""What the plant records per zone besides the command: the room temperature at t_k, the schedule, and
whether the zone's command was held (1: failsafe) rather than computed for this step (0)."""
NUM_FIELDS: Final[tuple[str, ...]] = PLANT_FIELDS + NUMERIC_BODY_FIELDS
"""Numeric per-zone columns: the plant's, then the command's numeric body fields in their order."""
STR_FIELDS: Final[tuple[str, ...]] = TEXT_BODY_FIELDS
"""Text per-zone columns: the command's text fields (``mode``, ``qp_status``)."""
_CMD_TYPES: Final = {f.name: f.type for f in msgspec.structs.fields(Command)}
INT_FIELDS: Final[frozenset[str]] = frozenset(
    {"failsafe"}
    | {
        f
        for f in NUMERIC_BODY_FIELDS
        if _CMD_TYPES[f] is int or getattr(_CMD_TYPES[f], "__origin__", None) is int
    }
)
"""Columns written as integers (``-1`` for a missing value)."""
_FIELDS: Final = Command.__struct_fields__
_num_of: Final = operator.itemgetter(*(_FIELDS.index(f) for f in NUMERIC_BODY_FIELDS))
_text_of: Final = operator.itemgetter(*(_FIELDS.index(f) for f in TEXT_BODY_FIELDS))
_astuple: Final = msgspec.structs.astuple


@dataclass
class Recorder:
    """Preallocated arrays for ``n_steps`` steps of ``zones``."""

    zones: tuple[str, ...]
    n_steps: int
    dt_s: float
    t_s: np.ndarray = field(init=False)
    t_out_c: np.ndarray = field(init=False)
    num: dict[str, np.ndarray] = field(init=False)
    text: dict[str, list[list[str]]] = field(init=False)
    n_done: int = 0

    def __post_init__(self) -> None:
        n, nz = self.n_steps, len(self.zones)
        self.t_s = np.arange(n) * self.dt_s
        self.t_out_c = np.full(n, np.nan)
        # one (n_steps, n_zones, n_fields) block; num[f] are its column views, so that a whole step can
        # be stored in one assignment (record_step)
        self._block = np.full((n, nz, len(NUM_FIELDS)), np.nan)
        self.num = {f: self._block[:, :, j] for j, f in enumerate(NUM_FIELDS)}
        self.text = {f: [[""] * nz for _ in range(n)] for f in STR_FIELDS}

    def record_step(
        self,
        k: int,
        t_out_c: float,
        t_room_c: Sequence[float],
        setpoint_c: Sequence[float],
        occupancy: Sequence[float],
        applied: Sequence[Command],
        failsafe: Sequence[bool],
    ) -> None:
        """Store step k: per zone (in ``zones`` order) the room temperature at t_k, the schedule, the
        command applied over [t_k, t_k+1) and whether it was held (failsafe) instead of computed."""
        self.t_out_c[k] = t_out_c
        self._block[k] = [
            (t, sp, occ, 1.0 if fs else 0.0, *_num_of(_astuple(c)))
            for t, sp, occ, c, fs in zip(t_room_c, setpoint_c, occupancy, applied, failsafe, strict=True)
        ]
        texts = [_text_of(_astuple(c)) for c in applied]
        for j, f in enumerate(STR_FIELDS):
            self.text[f][k] = [tx[j] for tx in texts]
        self.n_done = max(self.n_done, k + 1)

    def write_csv(self, path: Path) -> None:
        """Write the recorded rows (0 … n_done−1) as CSV; floats with 10 significant digits."""
        n = self.n_done
        zones = self.zones
        header = ["k", "t_s", "t_out_c"]
        for z in zones:
            header += [f"{z}.{f}" for f in NUM_FIELDS] + [f"{z}.{f}" for f in STR_FIELDS]
        fmt_parts = ["%d", "%.10g", "%.10g"]
        # integers as %s: an int, or "nan" where nothing was recorded (-1 would be a real shift)
        per_zone = ["%s" if f in INT_FIELDS else "%.12g" for f in NUM_FIELDS] + ["%s"] * len(STR_FIELDS)
        fmt_parts += per_zone * len(zones)
        fmt = ",".join(fmt_parts) + "\n"
        num = np.stack([self.num[f][:n] for f in NUM_FIELDS], axis=2)  # (n, nz, n_fields)
        num_int = {i for i, f in enumerate(NUM_FIELDS) if f in INT_FIELDS}
        with path.open("w", newline="") as fh:
            fh.write(",".join(header) + "\n")
            for k in range(n):
                row: list[object] = [k, self.t_s[k], self.t_out_c[k]]
                for zi in range(len(zones)):
                    vals = num[k, zi]
                    row += [
                        (int(x) if not math.isnan(x) else "nan") if i in num_int else x
                        for i, x in enumerate(vals)
                    ]
                    row += [self.text[f][k][zi] for f in STR_FIELDS]
                fh.write(fmt % tuple(row))


def read_csv(
    path: Path,
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, dict[str, np.ndarray], dict[str, list[list[str]]]]:
    """Read a time-series CSV back: (zones, t_s (n,), t_out_c (n,), numeric fields (n, nz), text fields).

    Vectorised (a year of 63,072 rows in about a second): the file holds no quoted cells, since zone
    names, modes and statuses never contain commas.
    """
    with path.open() as fh:
        first = fh.readline().strip()
    if not first:
        raise ValueError(f"{path}: empty time-series file")
    header = first.split(",")
    zones: list[str] = []
    for h in header[3:]:
        z = h.rsplit(".", 1)[0]
        if z not in zones:
            zones.append(z)
    col = {h: i for i, h in enumerate(header)}
    nz = len(zones)
    is_str = [h.rsplit(".", 1)[-1] in STR_FIELDS for h in header]
    num_cols = [i for i, s_ in enumerate(is_str) if not s_]
    str_cols = [i for i, s_ in enumerate(is_str) if s_]
    # numpy's C reader; ndmin=2 keeps a one-row file two-dimensional
    vals = np.loadtxt(path, delimiter=",", skiprows=1, usecols=num_cols, ndmin=2)
    strs = np.loadtxt(path, delimiter=",", skiprows=1, usecols=str_cols, dtype=str, ndmin=2)
    n = vals.shape[0]
    at = {c: j for j, c in enumerate(num_cols)}
    at_s = {c: j for j, c in enumerate(str_cols)}
    t_s = vals[:, at[1]].copy()
    t_out = vals[:, at[2]].copy()
    num = {f: vals[:, [at[col[f"{z}.{f}"]] for z in zones]].reshape(n, nz) for f in NUM_FIELDS}
    text = {f: strs[:, [at_s[col[f"{z}.{f}"]] for z in zones]].tolist() for f in STR_FIELDS}
    return tuple(zones), t_s, t_out, num, text
