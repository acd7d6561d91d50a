"""The PID baseline behind the same per-zone interface as :class:`~zone_controller.zone.ZoneLogic`.

PID acts on the supply-air temperature of the coupled plant directly (no decoupling), as practitioners
run it: velocity form with anti-windup, filtered derivative (none with SIMC on a first-order model),
the zone's supply-air limits and |ΔTu| limit, tuned by SIMC from the zone's own sampled first-order
model (neighbours unmeasured): τ = −dt/ln a, K = b/(1 − a), θ = dt/2 (the ZOH half-sample delay),
τc = max(θ, τ/2). An optional static outdoor feed-forward cancels the facade loss at steady state
(setting ``pid_feedforward``).

With ``pid_optimum_start`` (the ``pid-os`` of ``zonempc compare``) the PID gets what building
automation systems give it: an optimum start (:class:`~zone_controller.pid.OptimumStart`). A scheduled
setpoint rise is taken early by a lead time ``(w_next − band − T) / rate``, the recovery rate learned per
zone from the recoveries it observed (initial guess: the PID's own closed loop on the zone's
first-order model, :func:`~zone_controller.pid.closed_loop_recovery_rate`). The PID itself, its
anti-windup and limits are unchanged; it only follows the earlier setpoint.

It still publishes a plan (its neighbours' decoupling may use it): the room temperature predicted by
that first-order model with the supply air held, over the horizon.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.scenario.series import ZoneSchedule
from building.scenario.thermal import LocalModel, ThermalNetwork, local_model, network_from_scenario
from building.wire.messages import NO_RUN, Command
from zone_controller.controller import NeighbourPlan
from zone_controller.decoupling import coupled_model, known_input_per_step
from zone_controller.pid import (
    OptimumStart,
    PidController,
    closed_loop_recovery_rate,
    fopdt_from_discrete,
    simc_tuning,
)

__all__ = ["PidZone"]


class PidZone:
    """PID controller of one zone; ``begin`` / ``plan`` / ``command`` as ZoneLogic.

    Parameters
    ----------
    local : LocalModel
        The zone's own physics and its neighbours; its ``zone`` names the controller.
    dt_s : float
        The control step.
    settings : ControllerSettings
        Horizon (of the plan), supply-air limits, ``pid_feedforward``.
    schedule : ZoneSchedule
        The zone's setpoint (read at each step's ``t_s``; the occupancy is not used).
    """

    def __init__(
        self, local: LocalModel, dt_s: float, settings: ControllerSettings, schedule: ZoneSchedule
    ) -> None:
        cs = settings
        self.zone = local.zone
        self.settings = cs
        self.local = local
        self.neighbours = local.neighbours
        self.n_pred = cs.n_pred
        self.dt_s = float(dt_s)
        m = coupled_model(local, self.dt_s)
        self.a, self.b, self.d = float(-m.a[1]), float(m.b[0]), float(m.d[0])
        k_gain, tau_s, theta_s = fopdt_from_discrete(self.a, self.b, self.dt_s)
        self.tuning = simc_tuning(k_gain, tau_s, theta_s)
        k_ff = 0.0
        if cs.pid_feedforward and local.g_facade_w_per_k > 0:
            # pid.pid_feedforward_gain: −UA/(ρ c_p Q), ρ c_p Q being the supply air's conductance
            k_ff = -local.g_facade_w_per_k / local.g_flow_w_per_k
        self.pid = PidController(
            self.tuning,
            self.dt_s,
            u_min=cs.t_supply_min_c,
            u_max=cs.t_supply_max_c,
            du_max=cs.dt_supply_max_c,
            k_ff=k_ff,
        )
        self.schedule = schedule
        self.optimum_start: OptimumStart | None = None
        if cs.pid_optimum_start:
            rate = closed_loop_recovery_rate(self.tuning, self.a, self.b, self.dt_s)
            self.optimum_start = OptimumStart(self.dt_s, rate)
        self._w = float("nan")  # the setpoint of the step begun
        self.k = -1
        self.t_room_c = float("nan")
        self._t_out = 0.0
        self._u = float("nan")
        self._started = False
        self._busy_s = 0.0
        self._c0 = 0.0
        self._powers = self.a ** np.arange(1, cs.n_pred + 1)

    @classmethod
    def from_scenario(
        cls,
        zone: str,
        scn: Scenario,
        settings: ControllerSettings | None = None,
        schedule: ZoneSchedule | None = None,
        *,
        net: ThermalNetwork | None = None,
    ) -> PidZone:
        """The PID of ``zone`` in ``scn``; ``settings`` overrides the zone's own (``compare``),
        ``schedule`` the zone's profiles (default: the scenario's)."""
        cs = settings or scn.zones[scn.zone_index(zone)].controller
        sched = schedule if schedule is not None else ZoneSchedule.of_zone(scn, zone)
        return cls(
            local_model(net if net is not None else network_from_scenario(scn), zone), scn.dt_s, cs, sched
        )

    def begin(
        self, k: int, t_s: float, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray
    ) -> None:
        t0 = time.perf_counter()
        self.k = k
        self.t_room_c = float(t_room_c)
        self._t_out = float(t_out_forecast_c[0])
        # temperature rise per step from the fixed-temperature surfaces and the neighbours (for the plan)
        self._c0 = known_input_per_step(
            self.local, self.dt_s, np.asarray(t_nb_c, dtype=float), decoupled=False
        )
        os_ = self.optimum_start
        if os_ is None:
            w = self._w = self.schedule.at(t_s)[0]
        else:
            w_ahead = self.schedule.window(t_s, 0, os_.n_look + 1)[0]
            w = self._w = os_.setpoint(t_room_c, w_ahead)
        if not self._started:
            # bumpless: the supply air that holds the zone where it is (neighbours at their temperatures)
            g = self.local
            q_nb = float(np.asarray(g.g_neighbour_w_per_k) @ np.asarray(t_nb_c, dtype=float))
            q = g.g_loss_w_per_k * t_room_c - g.g_facade_w_per_k * self._t_out - g.q_boundary_w - q_nb
            lo, hi = self._step_limits(t_room_c)
            u0 = min(max(q / g.g_flow_w_per_k, lo), hi)
            self.pid.reset(t_room_c, w, u0, self._t_out)
            self._started = True
            self._u = u0
        else:
            lo, hi = self._step_limits(t_room_c)
            self._u = self.pid.step(t_room_c, w, self._t_out, u_lo=lo, u_hi=hi)
        self._busy_s = time.perf_counter() - t0

    def _step_limits(self, t_room_c: float) -> tuple[float, float]:
        """The supply-air range of this step: the box, narrowed by the air handler's mode (heating only:
        Tu >= T, cooling only: Tu <= T; ``ControllerSettings.supply_room_bounds``)."""
        cs = self.settings
        lo, hi = cs.t_supply_min_c, cs.t_supply_max_c
        d_lo, d_hi = cs.supply_room_bounds()
        if d_lo is not None:
            lo = min(max(lo, t_room_c + d_lo), hi)
        if d_hi is not None:
            hi = max(min(hi, t_room_c + d_hi), lo)
        return lo, hi

    def replay(
        self,
        k: int,
        t_s: float,
        t_room_c: float,
        t_nb_c: np.ndarray,
        t_out_forecast_c: np.ndarray,
        v_applied: float,
        t_supply_c: float | None = None,
    ) -> None:
        """Re-enter a past step (resync): run the PID on the recorded data, then hold the applied output."""
        self.begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)
        applied = float(t_supply_c if t_supply_c is not None else v_applied)
        self.pid.reset(t_room_c, self._w, applied, self._t_out)
        self._u = applied

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        # first-order prediction with Tu, T0 and the neighbours held: y(j) = a^j y + (1 − a^j) y_ss
        ss = (self.b * self._u + self.d * self._t_out + self._c0) / (1.0 - self.a)
        pred = self._powers * self.t_room_c + (1.0 - self._powers) * ss
        return NeighbourPlan(self.k, self.t_room_c, pred)

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        cs = self.settings
        u = self._u
        active = (1 if u <= cs.t_supply_min_c else 0) | (2 if u >= cs.t_supply_max_c else 0)
        return Command(
            run=NO_RUN,
            zone=self.zone,
            k=self.k,
            t_supply_c=float(u),
            v=float(u),
            mode="pid" if self.optimum_start is None else ("pid-os" if self.optimum_start.active else "pid"),
            shift=0,
            qp_status="none",
            v_min=float(cs.t_supply_min_c),
            v_max=float(cs.t_supply_max_c),
            active=int(active),
            stale=0,
            compute_s=float(self._busy_s),
        )
