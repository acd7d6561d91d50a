"""``clamp_supply``: the applied supply temperature within the hard limits, with the precedence the
zones' GPC and the centralised MPC share (box over the air handler's Tu − T(k) limits, both over the
rate limit): each limit holds whenever it can together with those above it, and when all can, the
result is the value nearest the solver's that meets them all."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from zone_controller.limits import clamp_supply


def test_the_reviewed_conflict_heating_only_against_the_rate_limit() -> None:
    # heating only (Tu >= T), Tu_prev = 20, |ΔTu| <= 2, room at 23: the room limit wins (Tu = 23)
    assert clamp_supply(21.0, (15.0, 35.0), 23.0, (0.0, None), 20.0, 2.0) == 23.0
    # without the conflict the rate limit holds
    assert clamp_supply(30.0, (15.0, 35.0), 21.0, (0.0, None), 20.0, 2.0) == 22.0
    # the box wins over the room limit
    assert clamp_supply(30.0, (15.0, 35.0), 36.0, (0.0, None), 34.0, None) == 35.0


def q(a: int, b: int) -> st.SearchStrategy[float]:
    """Quarter-kelvin values from a/4 to b/4 (exact in binary: the comparisons below are exact)."""
    return st.integers(a, b).map(lambda i: i * 0.25)


values = q(0, 240)


@given(
    tu=values, lo=q(40, 100), span=q(0, 100), t_room=values, rlo=st.one_of(st.none(), q(-20, 0)),
    rhi=st.one_of(st.none(), q(0, 20)), prev=values, dtu=st.one_of(st.none(), q(0, 20)),
)  # fmt: skip
def test_within_every_limit_that_can_hold(
    tu: float, lo: float, span: float, t_room: float, rlo: float | None, rhi: float | None,
    prev: float, dtu: float | None,
) -> None:  # fmt: skip
    box = (lo, min(lo + span, 60.0))
    out = clamp_supply(tu, box, t_room, (rlo, rhi), prev, dtu)
    assert box[0] <= out <= box[1]  # the box always holds
    room_lo = -np.inf if rlo is None else t_room + rlo
    room_hi = np.inf if rhi is None else t_room + rhi
    room_ok = max(box[0], room_lo) <= min(box[1], room_hi)
    if room_ok:  # the room limits hold whenever they can within the box
        assert room_lo - 1e-12 <= out <= room_hi + 1e-12
        rate_lo = -np.inf if dtu is None else prev - dtu
        rate_hi = np.inf if dtu is None else prev + dtu
        a, b = max(box[0], room_lo, rate_lo), min(box[1], room_hi, rate_hi)
        if a <= b:  # the rate limit too, when all three can; then the nearest such value to tu
            assert a - 1e-12 <= out <= b + 1e-12
            assert out == pytest.approx(min(max(tu, a), b), abs=1e-12)
