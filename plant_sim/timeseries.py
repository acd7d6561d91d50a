"""The run's time series: a preallocated recorder, and its CSV form.

Both the in-process simulation and the plant node record with it, so a distributed run and a
``simulate`` run produce the same file: ``simulate`` writes it once at the end (``write_csv``), the
plant node appends the steps as they are recorded (``stream_csv``: flushed at least every
``FLUSH_EVERY_S``, so a killed plant loses at most the last half second; ``read_csv`` reads such a
partial file, a torn last line included). Rows are steps k (time t_k = k·dt_s, the state at t_k and the
command held over [t_k, t_k+1)); per-zone columns are named ``<zone>.<field>``.

The columns are derived from the wire's ``Command`` (building.wire.messages): the plant's own fields
(``PLANT_FIELDS``) then the command's body, numeric (``NUMERIC_BODY_FIELDS``) and text
(``TEXT_BODY_FIELDS``). A field added to ``Command`` is a new column with no edit here.

Shapes: numeric per-zone fields are (n_steps, n_zones); ``t_s``/``t_out_c`` are (n_steps,).
"""

from __future__ import annotations

import functools
import io
import operator
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import msgspec
import numpy as np

from building.wire.messages import NUMERIC_BODY_FIELDS, TEXT_BODY_FIELDS, Command

__all__ = [
    "FLUSH_EVERY_S",
    "GUARD_FIELDS",
    "INT_FIELDS",
    "NUM_FIELDS",
    "PLANT_FIELDS",
    "STR_FIELDS",
    "Recorder",
    "read_csv",
]

Clock = Callable[[], float]
FLUSH_EVERY_S: Final = 0.5
"""How often a streamed time series (``Recorder.stream_csv``) is handed to the OS at the latest [s]."""

PLANT_FIELDS: Final[tuple[str, ...]] = (
    "t_room_c", "setpoint_c", "occupancy", "failsafe", "clipped", "rejected",
)  # fmt: skip
"""What the plant records per zone besides the command: the room temperature at t_k, the schedule,
whether the zone's command was held (1: failsafe) rather than computed for this step (0), whether its
supply-air temperature was clipped to the zone's limits (1), and how many messages on the zone's
command key the plant rejected while the step was open (malformed, another run, another zone's name,
a wrong step, a duplicate)."""
GUARD_FIELDS: Final[tuple[str, ...]] = ("clipped", "rejected")
"""Plant fields a time series written before they existed lacks (``read_csv`` reads them as 0)."""
NUM_FIELDS: Final[tuple[str, ...]] = PLANT_FIELDS + NUMERIC_BODY_FIELDS
"""Numeric per-zone columns: the plant's, then the command's numeric body fields in their order."""
STR_FIELDS: Final[tuple[str, ...]] = TEXT_BODY_FIELDS
"""Text per-zone columns: the command's text fields (``mode``, ``qp_status``)."""
_CMD_TYPES: Final = {f.name: f.type for f in msgspec.structs.fields(Command)}
INT_FIELDS: Final[frozenset[str]] = frozenset(
    {"failsafe", *GUARD_FIELDS}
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
    _sink: _Sink | None = field(init=False, default=None, repr=False)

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
        clipped: Sequence[bool] | None = None,
        rejected: Sequence[int] | None = None,
    ) -> None:
        """Store step k: per zone (in ``zones`` order) the room temperature at t_k, the schedule, the
        command applied over [t_k, t_k+1), whether it was held (failsafe) instead of computed, whether
        it was clipped to the supply limits and the messages of the zone rejected (default none)."""
        self.t_out_c[k] = t_out_c
        values = [_astuple(c) for c in applied]  # each command's fields, once
        nz = len(applied)
        clip = clipped if clipped is not None else (False,) * nz
        rej = rejected if rejected is not None else (0,) * nz
        self._block[k] = [
            (t, sp, occ, 1.0 if fs else 0.0, 1.0 if cl else 0.0, float(nr), *_num_of(vals))
            for t, sp, occ, vals, fs, cl, nr in zip(
                t_room_c, setpoint_c, occupancy, values, failsafe, clip, rej, strict=True
            )
        ]
        texts = [_text_of(vals) for vals in values]
        # interned: a decoded Command brings fresh str objects ("gpc", "skipped", ...) every step, and
        # keeping those for every zone and step grew the plant by ~40 MB over a year of 10-min steps
        # (benchmarks/soak.py); one shared object per distinct value instead
        for j, f in enumerate(STR_FIELDS):
            self.text[f][k] = [sys.intern(tx[j]) for tx in texts]
        self.n_done = max(self.n_done, k + 1)
        sink = self._sink
        if sink is not None and sink.clock() >= sink.due:  # the only cost per step of streaming
            self.flush_csv()

    # ---------------------------------------------------------------------------------- CSV
    def write_csv(self, path: Path) -> None:
        """Write the recorded rows (0 … n_done−1) as CSV; floats with 10 (time, outdoor) and 12 (zone
        fields) significant digits, integer fields as integers (``nan`` where nothing was recorded)."""
        with path.open("w", newline="") as fh:
            fh.write(self.csv_header())
            for lo in range(0, self.n_done, _BATCH):
                fh.write(self.csv_rows(lo, min(lo + _BATCH, self.n_done)))

    def csv_header(self) -> str:
        """The CSV's first line: ``k,t_s,t_out_c`` then ``<zone>.<field>`` per zone (numeric, then text)."""
        header = ["k", "t_s", "t_out_c"]
        for z in self.zones:
            header += [f"{z}.{f}" for f in NUM_FIELDS] + [f"{z}.{f}" for f in STR_FIELDS]
        return ",".join(header) + "\n"

    def csv_rows(self, lo: int, hi: int) -> str:
        """Rows ``lo … hi−1`` as CSV text (one ``%`` over the whole batch: the per-row cost is the
        number formatting, about 15 µs for the default building's 6 zones)."""
        m = hi - lo
        if m <= 0:
            return ""
        lay = _layout(len(self.zones))
        obj = np.empty((m, lay.width), dtype=object)
        obj[:, 0] = range(lo, hi)
        obj[:, 1] = self.t_s[lo:hi]
        obj[:, 2] = self.t_out_c[lo:hi]
        blk = self._block[lo:hi]
        obj[:, lay.float_cols] = blk[:, :, _FLOAT_J].reshape(m, -1)
        # integers as %s: an int, or "nan" where nothing was recorded (-1 would be a real shift)
        ints = blk[:, :, _INT_J].reshape(m, -1)
        missing = np.isnan(ints)
        as_int = np.where(missing, 0.0, ints).astype(np.int64).astype(object)
        as_int[missing] = "nan"
        obj[:, lay.int_cols] = as_int
        for f, cols in zip(STR_FIELDS, lay.str_cols, strict=True):
            obj[:, cols] = self.text[f][lo:hi]
        return (lay.fmt * m) % tuple(obj.ravel().tolist())

    def stream_csv(
        self, path: Path, *, every_s: float = FLUSH_EVERY_S, clock: Clock = time.monotonic
    ) -> None:
        """Append the rows to a new file ``path`` as they are recorded, flushed to the OS at least every
        ``every_s`` seconds (checked at each ``record_step``) and by ``flush_csv``/``close_csv``.

        Writes the header and the rows recorded so far now. The file must not exist (``FileExistsError``:
        an old run's file is never truncated). Rows go out in order 0, 1, …: the steps must be recorded
        in order (``Lockstep`` does). A process killed loses at most the rows of the last ``every_s``
        (data handed to the OS survives the process; a power cut is another matter: no fsync).
        """
        if self._sink is not None:
            raise RuntimeError(f"already streaming to {self._sink.path}")
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        self._sink = _Sink(path, fd, every_s, clock, clock() + every_s, 0)
        _write_all(fd, self.csv_header().encode())
        self.flush_csv()

    def flush_csv(self) -> int:
        """Append the rows recorded since the last flush to the streamed file; return how many."""
        sink = self._sink
        if sink is None:
            return 0
        lo, hi = sink.written, self.n_done
        if hi > lo:
            _write_all(sink.fd, self.csv_rows(lo, hi).encode())  # one write: rows whole, not torn
            sink.written = hi
        sink.due = sink.clock() + sink.every_s
        return hi - lo

    def flush_csv_if_due(self) -> int:
        """``flush_csv`` if ``every_s`` has passed since the last flush (for a caller's idle loop: rows
        recorded just before a pause in the steps do not wait for the next step); return the rows."""
        sink = self._sink
        return self.flush_csv() if sink is not None and sink.clock() >= sink.due else 0

    def close_csv(self) -> None:
        """Flush the last rows and close the streamed file (no-op when not streaming)."""
        sink = self._sink
        if sink is None:
            return
        try:
            self.flush_csv()
        finally:
            self._sink = None
            os.close(sink.fd)

    @property
    def streaming(self) -> Path | None:
        """The file being streamed to, if any."""
        return self._sink.path if self._sink is not None else None


@dataclass
class _Sink:
    path: Path
    fd: int
    every_s: float
    clock: Clock
    due: float  # clock time of the next flush
    written: int  # rows in the file


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


_BATCH: Final = 2048  # rows per formatting batch of write_csv
_FLOAT_J: Final = [j for j, f in enumerate(NUM_FIELDS) if f not in INT_FIELDS]
_INT_J: Final = [j for j, f in enumerate(NUM_FIELDS) if f in INT_FIELDS]


@dataclass(frozen=True)
class _Layout:
    """Where each field of a row goes, for ``n_zones`` zones (``Recorder.csv_rows``)."""

    width: int
    float_cols: np.ndarray
    int_cols: np.ndarray
    str_cols: tuple[np.ndarray, ...]
    fmt: str


@functools.cache
def _layout(n_zones: int) -> _Layout:
    w = len(NUM_FIELDS) + len(STR_FIELDS)
    per_zone = ["%s" if f in INT_FIELDS else "%.12g" for f in NUM_FIELDS] + ["%s"] * len(STR_FIELDS)
    return _Layout(
        width=3 + n_zones * w,
        float_cols=np.array([3 + zi * w + j for zi in range(n_zones) for j in _FLOAT_J], dtype=int),
        int_cols=np.array([3 + zi * w + j for zi in range(n_zones) for j in _INT_J], dtype=int),
        str_cols=tuple(
            np.array([3 + zi * w + len(NUM_FIELDS) + i for zi in range(n_zones)], dtype=int)
            for i in range(len(STR_FIELDS))
        ),
        fmt=",".join(["%d", "%.10g", "%.10g", *(per_zone * n_zones)]) + "\n",
    )


def read_csv(
    path: Path,
) -> tuple[tuple[str, ...], np.ndarray, np.ndarray, dict[str, np.ndarray], dict[str, list[list[str]]]]:
    """Read a time-series CSV back: (zones, t_s (n,), t_out_c (n,), numeric fields (n, nz), text fields).

    Vectorised (a year of 63,072 rows in about a second): the file holds no quoted cells, since zone
    names, modes and statuses never contain commas. A last line without its newline (a writer killed
    in the middle of it) is left out: the rows read are the ones written whole.
    """
    raw = path.read_text()
    if not raw.endswith("\n"):
        raw = raw[: raw.rfind("\n") + 1]  # "" when not even the header is whole
    first, _, body = raw.partition("\n")
    if not first.strip():
        raise ValueError(f"{path}: empty time-series file")
    header = first.strip().split(",")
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
    if body.strip():  # numpy's C reader; ndmin=2 keeps a one-row file two-dimensional
        vals = np.loadtxt(io.StringIO(body), delimiter=",", usecols=num_cols, ndmin=2)
        strs = np.loadtxt(io.StringIO(body), delimiter=",", usecols=str_cols, dtype=str, ndmin=2)
    else:  # the header alone (a run stopped before its first step was written)
        vals = np.empty((0, len(num_cols)))
        strs = np.empty((0, len(str_cols)), dtype=str)
    n = vals.shape[0]
    at = {c: j for j, c in enumerate(num_cols)}
    at_s = {c: j for j, c in enumerate(str_cols)}
    t_s = vals[:, at[1]].copy()
    t_out = vals[:, at[2]].copy()
    num = {
        f: vals[:, [at[col[f"{z}.{f}"]] for z in zones]].reshape(n, nz)
        if f not in GUARD_FIELDS or all(f"{z}.{f}" in col for z in zones)
        else np.zeros((n, nz))
        for f in NUM_FIELDS
    }
    text = {f: strs[:, [at_s[col[f"{z}.{f}"]] for z in zones]].tolist() for f in STR_FIELDS}
    return tuple(zones), t_s, t_out, num, text
