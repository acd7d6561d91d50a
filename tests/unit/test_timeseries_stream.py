"""The plant's time series on disk as the run goes (``Recorder.stream_csv``): the same bytes as
``write_csv``, flushed when due, never over an existing file; ``read_csv`` reads a partial file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from building.wire.messages import NO_RUN, Command
from plant_sim.timeseries import Recorder, read_csv

ZONES = ("a", "b", "c")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _record(rec: Recorder, k: int, rng: np.random.Generator) -> None:
    cmds = [
        Command(NO_RUN, z, k, *rng.normal(30.0, 5.0, 2).tolist(), "gpc", int(rng.integers(-1, 3)), "Solved",
                -1.0, float(rng.normal()), int(rng.integers(0, 2)), 0, float(rng.random()) * 1e-3)
        for z in ZONES
    ]  # fmt: skip
    fs = [bool(rng.random() < 0.1) for _ in ZONES]
    rec.record_step(k, float(rng.normal(5.0, 3.0)), rng.normal(21.0, 1.0, 3).tolist(), [22.0] * 3,
                    [float(k % 2)] * 3, cmds, fs)  # fmt: skip


def test_streamed_file_equals_write_csv_and_is_flushed_when_due(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    clock = FakeClock()
    n = 300
    rec = Recorder(ZONES, n, 500.0)
    path = tmp_path / "timeseries.csv"
    rec.stream_csv(path, every_s=1.0, clock=clock)
    assert path.read_text() == rec.csv_header()  # the header at once
    on_disk = []
    for k in range(n):
        clock.t += 0.013  # 77 steps per flush
        _record(rec, k, rng)
        rows = read_csv(path)[1].shape[0]
        on_disk.append(rows)
        assert k + 1 - rows <= 77, (k, rows)  # never more than a second of steps behind
    assert 0 < on_disk[-1] < n  # flushed along the way, not only at the end
    assert len(set(on_disk)) == n // 77 + 1
    rec.close_csv()
    ref = tmp_path / "ref.csv"
    rec.write_csv(ref)
    assert path.read_bytes() == ref.read_bytes()
    assert rec.streaming is None
    zones, t_s, _, num, text = read_csv(path)
    assert zones == ZONES
    assert t_s.shape == (n,)
    np.testing.assert_allclose(num["t_room_c"], rec.num["t_room_c"], rtol=1e-11)
    assert text["mode"] == rec.text["mode"]


def test_stream_never_overwrites_an_existing_file(tmp_path: Path) -> None:
    path = tmp_path / "timeseries.csv"
    path.write_text("an old run\n")
    rec = Recorder(ZONES, 3, 500.0)
    with pytest.raises(FileExistsError):
        rec.stream_csv(path)
    assert path.read_text() == "an old run\n"
    assert rec.streaming is None


def test_rows_recorded_before_the_stream_starts_are_written(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rec = Recorder(ZONES, 10, 500.0)
    for k in range(4):
        _record(rec, k, rng)
    path = tmp_path / "t.csv"
    rec.stream_csv(path, clock=FakeClock())
    assert read_csv(path)[1].shape == (4,)
    _record(rec, 4, rng)
    assert rec.flush_csv() == 1
    assert rec.flush_csv() == 0
    rec.close_csv()
    rec.close_csv()  # twice: nothing
    assert read_csv(path)[1].shape == (5,)


def test_read_csv_of_a_partial_file(tmp_path: Path) -> None:
    """A writer killed in the middle of a line: the whole rows are read, the torn one is left out;
    the header alone is zero rows; less than the header is an error."""
    rng = np.random.default_rng(3)
    rec = Recorder(ZONES, 20, 500.0)
    for k in range(20):
        _record(rec, k, rng)
    full = tmp_path / "full.csv"
    rec.write_csv(full)
    data = full.read_bytes()
    lines = data.split(b"\n")
    part = tmp_path / "part.csv"
    part.write_bytes(b"\n".join(lines[:8]) + b"\n" + lines[8][:37])  # header, 7 rows, a torn 8th
    zones, t_s, t_out, num, text = read_csv(part)
    np.testing.assert_allclose(t_out, rec.t_out_c[:7], rtol=1e-9)
    assert zones == ZONES
    assert t_s.tolist() == [500.0 * k for k in range(7)]
    np.testing.assert_allclose(num["v"], rec.num["v"][:7], rtol=1e-11)
    assert text["qp_status"] == rec.text["qp_status"][:7]
    part.write_bytes(lines[0] + b"\n")
    zones, t_s, _, num, text = read_csv(part)
    assert zones == ZONES
    assert t_s.shape == (0,)
    assert num["t_room_c"].shape == (0, 3)
    assert text["mode"] == []
    part.write_bytes(lines[0][:20])
    with pytest.raises(ValueError, match="empty"):
        read_csv(part)


def test_rows_before_a_pause_go_out_from_the_idle_loop(tmp_path: Path) -> None:
    """Steps recorded just after a flush, then no step for a while (a deadline): the plant's main loop
    calls flush_csv_if_due, so those rows do not wait for the next step."""
    rng = np.random.default_rng(5)
    clock = FakeClock()
    rec = Recorder(ZONES, 10, 500.0)
    path = tmp_path / "t.csv"
    rec.stream_csv(path, every_s=0.5, clock=clock)
    for k in range(3):
        clock.t += 0.1
        _record(rec, k, rng)
    assert rec.flush_csv_if_due() == 0  # not due yet
    assert read_csv(path)[1].shape == (0,)
    clock.t = 0.6  # no step since
    assert rec.flush_csv_if_due() == 3
    assert read_csv(path)[1].shape == (3,)
    assert rec.flush_csv_if_due() == 0
