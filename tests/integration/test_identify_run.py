"""`zonempc identify` through the distributed runtime (router, plant and zone processes over Zenoh on
loopback): the experiment's time series equals the in-process experiment to 1e-9 and the identified
models equal those of the in-process experiment to 1e-6; `run --models` equals `simulate` with them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from integration_helpers import print_logs

from building.scenario import load_scenario
from orchestrator.launch import stop_group
from plant_sim.timeseries import read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

MASS = "paper-six-offices-mass"


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("identify")


def _identify(base: Path, name: str, *extra: str) -> Path:
    log = base / f"{name}.log"
    out = base / f"{name}.toml"
    if (base / f"{name}.toml").exists():  # made by an earlier test of this module
        return base / f"{name}.toml"
    args = [sys.executable, "-m", "orchestrator", "identify", MASS, "--days", "1", "--seed", "3"]
    with log.open("wb") as fh:
        p = subprocess.Popen(
            [*args, "--out", str(out), "--no-report", *extra],
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        rc = p.wait(timeout=100)
    finally:
        stop_group(p, grace_s=2.0)
    if rc != 0:
        print_logs([log, *sorted((base / f"{name}-fit" / "experiment" / "logs").glob("*.log"))])
    assert rc == 0, log.read_text()
    return out


def test_distributed_experiment_equals_in_process(base: Path) -> None:
    from building.scenario.experiment import Excitation
    from orchestrator.identify import experiment_scenario, identify_in_process
    from orchestrator.simulate import simulate

    dist = _identify(base, "dist")
    scn = load_scenario(MASS)
    _, _, t_out_d, num_d, text_d = read_csv(base / "dist-fit" / "experiment" / "timeseries.csv")
    local = simulate(experiment_scenario(scn, 1, Excitation(seed=3))).recorder
    assert {m for row in text_d["mode"] for m in row} == {"excite"}
    assert t_out_d.size == local.n_steps == round(86400 / 500)
    for f in ("t_room_c", "t_supply_c"):
        assert np.max(np.abs(num_d[f] - local.num[f])) < 1e-9, f
    want = identify_in_process(scn, 1, Excitation(seed=3)).models
    for a, b in zip(load_scenario(str(dist)).models, want, strict=True):
        assert a.zone == b.zone
        assert np.max(np.abs(np.array(a.a) - np.array(b.a))) < 1e-6
        assert np.max(np.abs(np.array(a.b) - np.array(b.b))) < 1e-6


def test_run_with_models_equals_simulate(base: Path, tmp_path: Path) -> None:
    """`zonempc run --models`: the zone processes use the identified models (the lockstep trajectory
    equals the in-process simulate with the same models to 1e-9, and differs from the physical one)."""
    from building.scenario import builtin_text
    from orchestrator.identify import apply_models
    from orchestrator.simulate import simulate

    models = _identify(base, "dist")
    short = tmp_path / "short.toml"  # one day of the scenario (the occupancy start, not the outdoor step)
    short.write_text(builtin_text(MASS).replace("duration_s = 172800.0", "duration_s = 86400.0", 1))
    log = tmp_path / "run.log"
    out = tmp_path / "run"
    with log.open("wb") as fh:
        p = subprocess.Popen(
            [sys.executable, "-m", "orchestrator", "run", str(short), "--models", str(models),
             "--out", str(out), "--no-report"],
            stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    try:
        rc = p.wait(timeout=100)
    finally:
        stop_group(p, grace_s=2.0)
    if rc != 0:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
    assert rc == 0, log.read_text()
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    scn = load_scenario(str(short))
    assert scn.n_steps == 173
    want = simulate(apply_models(scn, models)).recorder
    physical = simulate(scn).recorder
    for f in ("t_room_c", "t_supply_c"):
        assert np.max(np.abs(num[f] - want.num[f])) < 1e-9, f
    assert np.max(np.abs(num["t_supply_c"] - physical.num["t_supply_c"])) > 0.1
