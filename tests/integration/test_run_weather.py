"""A user scenario whose weather is a local EPW file (a relative path) on the plant's host only.

``zonempc run`` from another folder: the plant resolves the file from the scenario's folder, the run
equals ``simulate`` of the same file with every controller feature of winter-week (occupancy shift
with delays, gains feed-forward, eq. 11). Then a plant and zones started by hand, the scenario and the
weather file deleted after the plant read them and before any zone starts: the zones get the
scenario from the plant and need no weather file (the State's forecast is their outdoor temperature).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import zenoh

from building.scenario import builtin_text, load_scenario
from building.transport.bus import wait_for_liveliness
from building.wire import keys
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv

pytestmark = pytest.mark.integration


def _my_week(folder: Path, duration_s: float) -> Path:
    """winter-week with its weather copied to ``folder/my-weather.epw``, as ``folder/my-week.toml``."""
    folder.mkdir(parents=True, exist_ok=True)
    src = resources.files("building.scenario.builtin") / "sample-winter.epw"
    with resources.as_file(src) as p:
        shutil.copy(p, folder / "my-weather.epw")
    text = builtin_text("winter-week").replace('file = "sample-winter.epw"', 'file = "my-weather.epw"')
    assert "my-weather.epw" in text
    text = re.sub(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s}", text)
    text = re.sub(r'(?m)^name = "winter-week"$', 'name = "my-week"', text)
    scn_file = folder / "my-week.toml"
    scn_file.write_text(text)
    return scn_file


def test_run_with_a_local_weather_file(tmp_path: Path) -> None:
    scn_file = _my_week(tmp_path / "site", 43000.0)  # half a day
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out), "--no-report"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=tmp_path,  # not the scenario's folder: the path must resolve from the file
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


def test_zones_need_no_weather_file(spawn_node, router: zenoh.Session, endpoint: str, tmp_path: Path) -> None:
    site = tmp_path / "plant-host"
    scn_file = _my_week(site, 21600.0)  # a quarter of a day
    ref = simulate(load_scenario(scn_file)).recorder
    b = "noweather"
    common = ["--connect", endpoint, "--building", b]
    out = tmp_path / "out"
    plant = spawn_node("plant", "plant_sim", str(scn_file), *common, "--out", str(out), "--wait-zones", "60")
    wait_for_liveliness(router, keys.all_alive(b, "plant"), 1, timeout_s=30)
    shutil.rmtree(site)  # the plant has read both files; nothing of them is left on this host
    zones = load_scenario("winter-week").zone_names
    for z in zones:  # no scenario argument: from the plant's queryable
        spawn_node(f"zone {z}", "zone_controller", z, *common)
    assert plant.proc.wait(timeout=90) == 0
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    assert not num["failsafe"].any()
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(num[f], ref.num[f], atol=1e-9, err_msg=f)


def test_a_scenario_derived_from_a_file_finds_its_relative_weather(tmp_path: Path) -> None:
    """A scenario made from a file in code (what `identify` and `--models` run: its text is not the
    file's) is handed to the plant as its copy in the run directory; the weather file it names
    relative to the original is copied beside it, so the run goes as simulate's."""
    import dataclasses

    from orchestrator.launch import run_distributed

    scn_file = _my_week(tmp_path / "site", 6 * 3600.0)
    base = load_scenario(scn_file)
    derived = dataclasses.replace(base, text=base.text + "\n# derived in code\n")
    out = tmp_path / "out"
    meta = run_distributed(derived, out, building="derived")
    assert meta["finished"]
    assert (out / "my-weather.epw").read_bytes() == (tmp_path / "site" / "my-weather.epw").read_bytes()
    ref = simulate(base).recorder
    _, _, t_out, num, _ = read_csv(out / "timeseries.csv")
    np.testing.assert_allclose(t_out, ref.t_out_c, atol=1e-9)
    np.testing.assert_allclose(num["t_room_c"], ref.num["t_room_c"], atol=1e-9)
