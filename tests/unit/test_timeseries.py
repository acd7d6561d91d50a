"""The time-series CSV round-trips: what the recorder wrote is what read_csv returns."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np

from building.scenario import load_scenario
from building.wire.messages import BODY_FIELDS, NO_RUN, Command
from orchestrator.simulate import simulate
from plant_sim.timeseries import INT_FIELDS, NUM_FIELDS, PLANT_FIELDS, STR_FIELDS, Recorder, read_csv

_replace = msgspec.structs.replace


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


def test_one_row_and_unrecorded_steps(tmp_path: Path) -> None:
    rec = Recorder(("a", "b"), 3, 500.0)
    cmds = [
        Command(NO_RUN, "a", 0, 30.0, 1.5, "gpc", 2, "skipped", -1.0, 4.0, 5, 1, 1e-4),
        Command(NO_RUN, "b", 0, 25.0, 0.5, "pid", 0, "none", -2.0, 3.0, 0, 0, 2e-4),
    ]
    rec.record_step(0, 4.0, [21.0, 20.5], [22.0, 22.0], [0.0, 1.0], cmds, [False, True])
    path = tmp_path / "one.csv"
    rec.write_csv(path)
    zones, t_s, _, num, text = read_csv(path)
    assert zones == ("a", "b")
    assert t_s.shape == (1,)
    assert num["t_room_c"].tolist() == [[21.0, 20.5]]
    assert num["shift"].tolist() == [[2.0, 0.0]]
    rec.record_step(
        1, 4.0, [21.0, 20.5], [22.0, 22.0], [0.0, 1.0], [cmds[0], _replace(cmds[1], shift=-1)], [0, 0]
    )
    rec.write_csv(path)
    _, _, _, num, _ = read_csv(path)
    assert num["shift"][1].tolist() == [2.0, -1.0]  # a delayed shift (-1) is a value, not "missing"
    assert num["failsafe"][0].tolist() == [0.0, 1.0]
    assert text["mode"][0] == ["gpc", "pid"]
    assert rec.n_done == 2
    assert np.isnan(rec.num["v"][2:]).all()  # steps never recorded stay NaN (and are not written)


def test_columns_and_rows_are_derived_from_the_command() -> None:
    """Every field of the wire Command after (run, zone, k) is a column, recorded as the command carries
    it; nothing here names a field by hand, so a field added to Command must show up on its own."""
    fields = msgspec.structs.fields(Command)
    body = [f for f in fields if f.name not in ("run", "zone", "k")]
    assert [f.name for f in body] == list(BODY_FIELDS)
    assert set(NUM_FIELDS) | set(STR_FIELDS) == set(PLANT_FIELDS) | set(BODY_FIELDS)
    assert NUM_FIELDS[: len(PLANT_FIELDS)] == PLANT_FIELDS
    # a command with a distinct value in every body field, recorded, reads back field by field
    values: list[object] = []
    for i, f in enumerate(body):
        if f.type is str or getattr(f.type, "__origin__", None) is str:
            values.append(f"text{i}")
        elif f.type is int or getattr(f.type, "__origin__", None) is int:
            values.append(10 + i)
        else:
            values.append(0.25 + i)
    cmd = Command(NO_RUN, "a", 0, *values)
    rec = Recorder(("a",), 1, 500.0)
    rec.record_step(0, 0.0, [20.0], [21.0], [1.0], [cmd], [False])
    for f in BODY_FIELDS:
        got = rec.text[f][0][0] if f in STR_FIELDS else rec.num[f][0, 0]
        assert got == getattr(cmd, f), f
        assert (f in INT_FIELDS) == (type(getattr(cmd, f)) is int), f
    # the controllers return that same Command (the zone node only stamps the run on it)
    res_scn = load_scenario("paper-constrained")
    from zone_controller.factory import make_zone_controller

    zl = make_zone_controller("central", res_scn)
    n_nb = len(zl.neighbours)
    zl.begin(0, 0.0, 21.0, np.full(n_nb, 21.0), np.full(zl.n_pred, 5.0))
    zl.plan(None)
    assert type(zl.command(None)) is Command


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


def test_text_of_decoded_commands_is_shared_across_steps() -> None:
    # a decoded Command brings fresh str objects every step; keeping one per zone and step grew the
    # plant by ~40 MB over a year of 10-min steps (benchmarks/soak.py)
    rec = Recorder(("a",), 3, 500.0)
    wire = Command(NO_RUN, "a", 0, 30.0, 1.5, "gpc", 0, "skipped", -1.0, 4.0, 0, 0, 1e-4).to_bytes()
    for k in range(3):
        rec.record_step(k, 4.0, [21.0], [22.0], [0.0], [Command.from_bytes(wire)], [False])
    for f in STR_FIELDS:
        assert rec.text[f][0][0] is rec.text[f][2][0], f
