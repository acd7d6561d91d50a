"""`zonempc run` of a user scenario whose weather is a local EPW file (a relative path): the zones get
the scenario from the plant and still find the file; the run equals `simulate` of the same file, with
every controller feature of winter-week (occupancy shift with delays, gains feed-forward, eq. 11)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from building.scenario import builtin_text, load_scenario
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv

pytestmark = pytest.mark.integration


def test_run_with_a_local_weather_file(tmp_path: Path) -> None:
    src = resources.files("building.scenario.builtin") / "sample-winter.epw"
    with resources.as_file(src) as p:
        shutil.copy(p, tmp_path / "my-weather.epw")
    text = builtin_text("winter-week").replace('file = "sample-winter.epw"', 'file = "my-weather.epw"')
    assert "my-weather.epw" in text
    text = re.sub(r"(?m)^duration_s\s*=.*$", "duration_s = 43000.0", text)  # half a day
    text = re.sub(r'(?m)^name = "winter-week"$', 'name = "my-week"', text)
    scn_file = tmp_path / "my-week.toml"
    scn_file.write_text(text)
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out), "--no-report"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=tmp_path.parent,  # not the scenario's folder: the path must resolve from the file
    )
    assert r.returncode == 0, r.stdout + r.stderr
    ref = simulate(load_scenario(scn_file)).recorder
    _, _, t_out, num, txt = read_csv(out / "timeseries.csv")
    np.testing.assert_allclose(t_out, ref.t_out_c, atol=1e-9)
    # every feature of winter-week over the wire: shift with delays (negative shifts), gains feed-forward
    for f in ("t_room_c", "t_supply_c", "v"):
        np.testing.assert_allclose(num[f], ref.num[f], atol=1e-9, err_msg=f)
    np.testing.assert_array_equal(num["shift"], ref.num["shift"])
    assert txt["mode"] == ref.text["mode"]
    assert (num["shift"] < 0).any()  # delayed references were chosen and crossed the wire
    assert not num["failsafe"].any()
