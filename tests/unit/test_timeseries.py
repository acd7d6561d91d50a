"""The time-series CSV round-trips: what the recorder wrote is what read_csv returns."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from building.scenario import load_scenario
from building.scenario.timeseries import NUM_FIELDS, Recorder, read_csv
from orchestrator.simulate import simulate


def test_csv_round_trip(tmp_path: Path) -> None:
    res = simulate(load_scenario("paper-constrained"))
    rec = res.recorder
    path = tmp_path / "timeseries.csv"
    rec.write_csv(path)
    zones, t_s, t_out, num, text = read_csv(path)
    assert zones == rec.zones
    assert np.array_equal(t_s, rec.t_s)
    assert np.allclose(t_out, rec.t_out_c, rtol=1e-10)
    for f in NUM_FIELDS:
        # floats keep 12 significant digits
        assert np.allclose(num[f], rec.num[f], rtol=1e-11, atol=1e-12, equal_nan=True), f
    assert text == rec.text
    assert set(text["qp_status"][0]) <= {"skipped", "Solved", "AlmostSolved"}


def test_one_row_and_unrecorded_fields(tmp_path: Path) -> None:
    rec = Recorder(("a", "b"), 3, 500.0)
    rec.record(0, 4.0, {"t_room_c": [21.0, 20.5]}, ["gpc", "pid"], ["skipped", "none"])
    path = tmp_path / "one.csv"
    rec.write_csv(path)
    zones, t_s, _, num, text = read_csv(path)
    assert zones == ("a", "b")
    assert t_s.shape == (1,)
    assert num["t_room_c"].tolist() == [[21.0, 20.5]]
    assert num["shift"].tolist() == [[-1.0, -1.0]]  # an integer field never recorded reads back as -1
    assert np.isnan(num["v"]).all()
    assert text["mode"] == [["gpc", "pid"]]


def test_interrupted_simulation_keeps_the_steps_done(tmp_path: Path) -> None:
    """Ctrl-C in the middle of `simulate`: the steps done are recorded (and written), nothing else."""
    from orchestrator.results import write_run

    def ctrl_c_at_1000(n: int) -> None:
        if n >= 1000:
            raise KeyboardInterrupt

    scn = load_scenario("winter-week")
    res = simulate(scn, progress=ctrl_c_at_1000, progress_every=500)
    assert res.interrupted
    assert res.recorder.n_done == 1000
    write_run(tmp_path, scn, res.recorder, {"interrupted": True})
    zones, t_s, *_ = read_csv(tmp_path / "timeseries.csv")
    assert t_s.shape == (1000,)
    assert zones == scn.zone_names
