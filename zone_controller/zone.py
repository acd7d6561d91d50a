"""One zone's controller logic: GPC + decoupling + occupancy shift + limits, transport-agnostic.

The same object runs inside ``zonempc simulate`` (plans handed over in memory) and inside the zone
node (plans arriving over Zenoh), so both follow one code path. Per step (design.md, "One step over
Zenoh"):

1. ``begin(k, t_room_c, t_nb_c, t_out_forecast_c)`` with the plant's state of step k;
2. ``plan(nb_plans_prev)`` solves with the neighbours' plans of k−1 (shifted one step) and returns this
   zone's plan: its predicted temperature trajectory;
3. ``command(nb_plans)`` with the neighbours' plans of step k recomputes the limits, re-solves when they
   changed, maps v to the supply-air temperature (eq. 4) and commits the applied input.

Shapes: neighbour vectors are (n_nb,) in ``neighbours`` order; trajectories (n_pred,).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.thermal import local_model, network_from_scenario
from zone_controller.decoupling import Decoupler, coupled_model, known_input_per_step, make_decoupler
from zone_controller.gpc import Gpc, GpcTuning

__all__ = ["NeighbourPlan", "ZoneCommand", "ZoneLogic"]


@dataclass(frozen=True, slots=True)
class NeighbourPlan:
    """A zone's plan of step k: y(k) and ŷ(k+1 … k+n_pred) (n_pred,)."""

    k: int
    t_room_c: float
    t_pred_c: np.ndarray
    stale: bool = False

    def shifted(self) -> NeighbourPlan:
        """The plan moved on by one step (last value held): what a late or missing plan is replaced by."""
        p = self.t_pred_c
        return NeighbourPlan(self.k + 1, float(p[0]), np.append(p[1:], p[-1]), stale=True)


@dataclass(frozen=True, slots=True)
class ZoneCommand:
    """What a zone sends to the plant for step k, plus what the time series records."""

    zone: str
    k: int
    t_supply_c: float
    v: float
    mode: str  # "gpc" | "gpc-dist" (Λu = 0, eq. 11) | "gpc-nodec" | ...
    shift: int  # chosen occupancy shift [steps] (eq. 15)
    qp_status: str  # "skipped" when the unconstrained move met every limit
    v_min: float  # v-limits of the applied step
    v_max: float
    active: int  # bitmask of active constraints (see ACTIVE_* in zone_controller.limits)
    stale: int  # neighbour plans that were missing or late
    compute_s: float


class ZoneLogic:
    """GPC controller of one zone built from the scenario.

    Parameters
    ----------
    zone : str
    scn : Scenario
    setpoint_c, occupancy : (n_total,) ndarray
        The zone's schedules sampled at every step, long enough for k + n_pred + shift_candidates.
    settings : ControllerSettings, optional
        Overrides the zone's own settings (``compare`` uses this).
    """

    def __init__(
        self,
        zone: str,
        scn: Scenario,
        setpoint_c: np.ndarray,
        occupancy: np.ndarray,
        settings: ControllerSettings | None = None,
    ) -> None:
        self.zone = zone
        zspec = scn.zones[scn.zone_index(zone)]
        cs = settings or zspec.controller
        self.settings = cs
        self.local = local_model(network_from_scenario(scn), zone)
        self.neighbours = self.local.neighbours
        self.dt_s = scn.dt_s
        self.decoupler: Decoupler | None = None
        if cs.decoupling:
            self.decoupler = make_decoupler(self.local, scn.dt_s, cs.tc_s, cs.kc)
            model = self.decoupler.model
        else:
            model = coupled_model(self.local, scn.dt_s)
        self.gpc = Gpc(model, GpcTuning(cs.n_pred, cs.n_ctrl, cs.lambda_y, cs.lambda_u, cs.disturbance_comp))
        self.n_pred = cs.n_pred
        n_cand = cs.shift_candidates if cs.shift else 1
        self.n_cand = n_cand
        need = scn.n_steps + cs.n_pred + n_cand
        if setpoint_c.shape[0] < need or occupancy.shape[0] < need:
            raise ValueError(f"schedules must cover {need} steps, got {setpoint_c.shape[0]}")
        # w(k+1+s … k+n_pred+s) for all k, s: row r of the window view is setpoint[r : r + n_pred]
        self._w_rows = np.lib.stride_tricks.sliding_window_view(setpoint_c, cs.n_pred)
        self._g_rows = np.lib.stride_tricks.sliding_window_view(occupancy, cs.n_pred)
        self._nb_zero = np.zeros(len(self.neighbours))
        self.k = -1
        self.t_room_c = float("nan")
        self.t_nb_c = self._nb_zero
        self._started = False
        self._du: np.ndarray = np.zeros(cs.n_ctrl)
        self._y_pred: np.ndarray = np.zeros(cs.n_pred)
        self._shift = 0
        self._t0 = 0.0

    # ------------------------------------------------------------------------------------------
    def begin(self, k: int, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray) -> None:
        """Take the plant's state of step k; ``t_out_forecast_c`` holds T0(k … k+n_pred−1)."""
        self._t0 = time.perf_counter()
        self.k = k
        self.t_room_c = float(t_room_c)
        self.t_nb_c = np.asarray(t_nb_c, dtype=float)
        if not self._started:
            m = self.gpc.model
            v0 = float(t_out_forecast_c[0])
            # bumpless start: the input that holds the model at y in steady state, given the known
            # constant inputs (fixed-temperature surfaces; neighbours when not decoupled)
            c0 = known_input_per_step(self.local, self.dt_s, self.t_nb_c, self.decoupler is not None)
            u0 = (m.a.sum() * t_room_c - m.d.sum() * v0 - c0) / m.b.sum()
            self.gpc.reset(t_room_c, u0, v0)
            self._started = True
        self.gpc.prepare(self.t_room_c, t_out_forecast_c)

    def replay(
        self, k: int, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray, v_applied: float
    ) -> None:
        """Re-enter a past step from the plant's history without solving (resync after a restart).

        ``v_applied`` is the input the zone's model saw at k: v with decoupling, Tu without.
        Replaying steps 0 … k−1 in order rebuilds exactly the controller state of an uninterrupted run.
        """
        self.begin(k, t_room_c, t_nb_c, t_out_forecast_c)
        self.gpc.commit(float(v_applied))

    def _solve(self) -> None:
        """Unconstrained solution, with the occupancy shift search when enabled (eq. 15)."""
        if self.n_cand == 1:
            self._du, self._y_pred = self.gpc.solve(self._w_rows[self.k + 1])
            self._shift = 0
            return
        cs = self.settings
        k = self.k
        w_cand = self._w_rows[k + 1 : k + 1 + self.n_cand].T  # (n_pred, n_cand), column s shifted by s
        du, y_pred = self.gpc.solve_many(w_cand)
        w = w_cand[:, 0]
        gam = self._g_rows[k + 1]
        cost = cs.delta_y * (np.abs(y_pred - w[:, None]) * gam[:, None]).sum(axis=0)
        cost += cs.delta_u * np.abs(du).sum(axis=0)
        s = int(np.argmin(cost))
        self._shift = s
        self._du, self._y_pred = du[:, s], y_pred[:, s]

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        """Step 2: solve and return this zone's plan of step k."""
        self._solve()
        return NeighbourPlan(self.k, self.t_room_c, self._y_pred.copy())

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> ZoneCommand:
        """Step 3: map v to Tu with the neighbours' plans of step k, commit, return the command."""
        cs = self.settings
        u = float(self.gpc.u_prev + self._du[0])
        stale = 0
        if self.decoupler is not None:
            dt_nb = self._nb_zero
            if nb_plans is not None and self.neighbours:
                dt_nb = np.empty(len(self.neighbours))
                for i, z in enumerate(self.neighbours):
                    p = nb_plans.get(z)
                    if p is None:
                        dt_nb[i] = 0.0
                        stale += 1
                    else:
                        dt_nb[i] = p.t_pred_c[0] - self.t_nb_c[i]
                        stale += p.stale
            off = self.decoupler.offset(self.t_room_c, self.t_nb_c, dt_nb)
            e_v = self.decoupler.e_v
            v_min = (cs.t_supply_min_c - off) / e_v
            v_max = (cs.t_supply_max_c - off) / e_v
        else:
            v_min, v_max = cs.t_supply_min_c, cs.t_supply_max_c
            off, e_v = 0.0, 1.0
        active = 0
        if u < v_min:
            u, active = v_min, 1
        elif u > v_max:
            u, active = v_max, 2
        t_supply = e_v * u + off
        self.gpc.commit(u)
        mode = "gpc-dist" if self.gpc.dist_mode else "gpc"
        if self.decoupler is None:
            mode += "-nodec"
        return ZoneCommand(
            zone=self.zone,
            k=self.k,
            t_supply_c=t_supply,
            v=u,
            mode=mode,
            shift=self._shift,
            qp_status="skipped",
            v_min=v_min,
            v_max=v_max,
            active=active,
            stale=stale,
            compute_s=time.perf_counter() - self._t0,
        )
