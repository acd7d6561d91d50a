"""The one-product step of ZoneLogic (``_OneProduct``) is the step by parts, to rounding.

Each scenario is simulated twice, with the one-product path and with it switched off (every
controller then runs Gpc.prepare/solve, Limits.own_part/rhs/feasible one after the other); the
trajectories, supply air, modes and solver outcomes must agree. The scenarios cover the default
building (decoupled, unconstrained), eq. 11 switching (paper-disturbance), the box limits reached
with QP solves (paper-constrained), no decoupling (paper-decoupling) and gains feed-forward (a
paper-compare variant without the shift search, which is the one case the product does not cover).
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from building.scenario import builtin_text, parse_scenario
from orchestrator.simulate import simulate
from zone_controller import zone as zone_mod


def _scenario(name: str, days: float | None = None, no_shift: bool = False):  # type: ignore[no-untyped-def]
    text = builtin_text(name)
    if days is not None:
        text = re.sub(r"(?m)^duration_s\s*=.*$", f"duration_s = {days * 86400.0:.1f}", text)
    if no_shift:
        text = re.sub(r"(?m)^shift\s*=\s*true", "shift = false", text)
    return parse_scenario(text, f"test:{name}")


@pytest.mark.parametrize(
    ("name", "days", "no_shift"),
    [
        ("paper-six-offices", 2.0, False),
        ("paper-disturbance", None, False),
        ("paper-constrained", None, False),
        ("paper-decoupling", None, False),
        ("paper-compare", 1.0, True),
    ],
)
def test_one_product_equals_the_step_by_parts(
    name: str, days: float | None, no_shift: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    scn = _scenario(name, days, no_shift)
    fast = simulate(scn)
    used = []
    orig_init = zone_mod.ZoneLogic.__init__

    def by_parts(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        orig_init(self, *args, **kwargs)
        used.append(self._one is not None)
        self._one = None

    monkeypatch.setattr(zone_mod.ZoneLogic, "__init__", by_parts)
    slow = simulate(_scenario(name, days, no_shift))
    assert all(used), "the one-product path was not in use for every zone"
    a, b = fast.recorder, slow.recorder
    assert a.n_done == b.n_done == scn.n_steps
    for f in ("t_room_c", "t_supply_c", "v", "v_min", "v_max"):
        np.testing.assert_allclose(a.num[f], b.num[f], rtol=0, atol=1e-9, err_msg=f)
    np.testing.assert_array_equal(a.num["active"], b.num["active"])
    assert a.text["mode"] == b.text["mode"]
    assert a.text["qp_status"] == b.text["qp_status"]


def test_one_product_is_used_where_it_applies_and_covers_qp_steps() -> None:
    """paper-constrained reaches its limits: some steps must go through the QP (by parts)."""
    res = simulate(_scenario("paper-constrained"))
    statuses = {s for row in res.recorder.text["qp_status"] for s in row}
    assert "skipped" in statuses
    assert statuses - {"skipped"}, "no QP step: the fallback to the step by parts was not exercised"
