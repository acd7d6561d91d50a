"""A plant written from docs/protocol.md, docs/model.md and docs/scenario-format.md alone.

It imports nothing from the project's packages (building, plant_sim, zone_controller, orchestrator):
only zenoh, msgpack, numpy, scipy, tomllib and the standard library. It is the conformance check of
the documentation: if the unmodified zones are controlled by it, a gateway vendor can write a plant
from the docs.

What it does (docs/protocol.md, "A real building instead of the simulator"):

- parses the scenario TOML itself and derives the coupled thermal model (docs/model.md "Plant",
  docs/scenario-format.md): C = ρ c_p V, g_flow = ρ c_p Q, g = U·A per wall / boundary / facade;
- integrates it exactly with every input held over a step (zero-order hold, matrix exponential of the
  augmented system);
- serves ``zonempc/<b>/scenario`` and ``zonempc/<b>/plant/history?since=<k>``, then declares its token
  ``zonempc/<b>/alive/plant/<id>``;
- publishes ``State`` (tag ``state/4``) every step and collects each zone's ``Command``; a zone whose
  command misses the deadline gets its last command held (before any: Tu = T, neutral), recorded
  ``failsafe``;
- runs for as many steps as it is told, also past the scenario's ``duration_s``: every profile is a
  function of time defined for any t ≥ 0 (constant, steps, daily, weekly; EPW files are not supported
  here), so the outdoor temperature, its forecast and the gains beyond the span are the profiles'
  values there.
"""

from __future__ import annotations

import json
import math
import random
import threading
import time
import tomllib
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import zenoh
from scipy.linalg import expm

TAG_STATE = "state/4"
TAG_COMMAND = "command/4"
TAG_HISTORY = "history/4"
TAG_SCENARIO = "scenario/4"
HISTORY_ROWS_PER_REPLY = 256


# --- profiles (docs/scenario-format.md, "Profiles") -------------------------------------------------


def profile_value(p: Any, t: float) -> float:
    """The value of a profile at time t (s since Monday 00:00); times before 0 read the value at 0."""
    t = max(t, 0.0)
    if isinstance(p, (int, float)) and not isinstance(p, bool):
        return float(p)
    kind = p["kind"]
    if kind == "constant":
        return float(p["value"])
    if kind == "steps":
        v = float(p["initial"])
        for ts, val in zip(p["times_s"], p["values"], strict=True):
            if t >= ts:
                v = float(val)
        return v
    if kind == "daily":
        hours = [float(h) for h in p["hours"]]
        vals = [float(v) for v in p["values"]]
        h = (t % 86400.0) / 3600.0
        xs = [hours[-1] - 24.0, *hours, hours[0] + 24.0]
        ys = [vals[-1], *vals, vals[0]]
        return float(np.interp(h, xs, ys))
    if kind == "weekly":
        days = p.get("days", [0, 1, 2, 3, 4])
        start_h = float(p.get("start_h", 8.0))
        end_h = float(p.get("end_h", 18.0))
        day = int(t // 86400.0) % 7
        h = (t % 86400.0) / 3600.0
        inside = day in days and start_h <= h < end_h
        return float(p.get("value_in", 1.0) if inside else p.get("value_out", 0.0))
    raise NotImplementedError(f"profile kind {kind!r} is not supported by the docs-only plant")


# --- the scenario and the model ---------------------------------------------------------------------


@dataclass
class Model:
    name: str
    dt_s: float
    duration_s: float
    n_steps: int
    forecast: str
    zones: list[str]
    n_forecast: int
    t_init_c: np.ndarray
    c_j_per_k: np.ndarray
    g_flow: np.ndarray
    g_fac: np.ndarray
    g_walls: np.ndarray  # (n, n) symmetric, zero diagonal
    g_bnd: np.ndarray
    q_bnd: np.ndarray  # Σ g_ib T_b per zone [W]
    gains: list[Any]
    occupant_gain_w: np.ndarray
    occupancy: list[Any]
    t_out: Any
    outdoor_steps: list[tuple[float, float]]
    windows: list[tuple[int, float, float, float]]  # zone index, start, end, ua
    _cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)

    def t_out_at(self, t: float) -> float:
        return profile_value(self.t_out, t) + sum(d for ts, d in self.outdoor_steps if t >= ts)

    def gains_at(self, t: float) -> np.ndarray:
        return np.array(
            [
                profile_value(g, t) + og * profile_value(o, t)
                for g, og, o in zip(self.gains, self.occupant_gain_w, self.occupancy, strict=True)
            ]
        )

    def g_fac_at(self, t: float) -> np.ndarray:
        g = self.g_fac.copy()
        for i, start, end, ua in self.windows:
            if start <= t < end:
                g[i] += ua
        return g

    def discretisation(self, g_fac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = g_fac.tobytes()
        if key not in self._cache:
            n = len(self.zones)
            c = self.c_j_per_k
            a = self.g_walls / c[:, None]
            a -= np.diag((g_fac + self.g_flow + self.g_walls.sum(axis=1) + self.g_bnd) / c)
            m = np.zeros((3 * n, 3 * n))
            m[:n, :n] = a
            m[:n, n : 2 * n] = np.diag(self.g_flow / c)
            m[:n, 2 * n :] = np.eye(n)
            em = expm(m * self.dt_s)
            self._cache[key] = (em[:n, :n].copy(), em[:n, n : 2 * n].copy(), em[:n, 2 * n :].copy())
        return self._cache[key]

    def step(self, k: int, t_room: np.ndarray, t_supply: np.ndarray) -> np.ndarray:
        """T(k+1) from T(k) with Tu, T0, K and the facades held over [t_k, t_k+1)."""
        t = k * self.dt_s
        g_fac = self.g_fac_at(t)
        phi, gam_u, gam_e = self.discretisation(g_fac)
        e = (self.gains_at(t) + g_fac * self.t_out_at(t) + self.q_bnd) / self.c_j_per_k
        return phi @ t_room + gam_u @ t_supply + gam_e @ e

    def forecast_at(self, k: int) -> list[float]:
        if self.forecast == "persistent":
            return [self.t_out_at(k * self.dt_s)] * self.n_forecast
        return [self.t_out_at((k + j) * self.dt_s) for j in range(self.n_forecast)]


def load_model(toml_text: str) -> Model:
    doc = tomllib.loads(toml_text)
    sc = doc["scenario"]
    phys = doc.get("physics", {})
    rho = float(phys.get("rho_kg_per_m3", 1.2))
    cp = float(phys.get("cp_j_per_kgk", 1005.0))
    zones = doc["zones"]
    names = [z["name"] for z in zones]
    idx = {z: i for i, z in enumerate(names)}
    n = len(names)
    ctrl = doc.get("controller", {})
    n_pred = [int(z.get("controller", {}).get("n_pred", ctrl.get("n_pred", 20))) for z in zones]
    vol = np.array(
        [
            float(z["volume_m3"]) if "volume_m3" in z else float(z["length_m"]) * z["width_m"] * z["height_m"]
            for z in zones
        ]
    )
    g_walls = np.zeros((n, n))
    for w in doc.get("walls", []):
        i, j = (idx[z] for z in w["zones"])
        g_walls[i, j] = g_walls[j, i] = float(w["area_m2"]) * float(w["u_w_per_m2k"])
    g_bnd = np.zeros(n)
    q_bnd = np.zeros(n)
    for b in doc.get("boundaries", []):
        g = float(b["area_m2"]) * float(b["u_w_per_m2k"])
        g_bnd[idx[b["zone"]]] += g
        q_bnd[idx[b["zone"]]] += g * float(b["t_c"])
    g_fac = np.zeros(n)
    for f in doc.get("facades", []):
        g_fac[idx[f["zone"]]] += float(f["area_m2"]) * float(f["u_w_per_m2k"])
    steps: list[tuple[float, float]] = []
    windows: list[tuple[int, float, float, float]] = []
    for ev in doc.get("events", []):
        if ev["kind"] == "outdoor_step":
            steps.append((float(ev["t_s"]), float(ev["delta_c"])))
        elif ev["kind"] == "window":
            s = float(ev["start_s"])
            windows.append((idx[ev["zone"]], s, s + float(ev["duration_s"]), float(ev["ua_w_per_k"])))
    dt = float(sc["dt_s"])
    dur = float(sc["duration_s"])
    return Model(
        name=sc["name"],
        dt_s=dt,
        duration_s=dur,
        n_steps=round(dur / dt),
        forecast=sc.get("forecast", "perfect"),
        zones=names,
        n_forecast=max(n_pred),
        t_init_c=np.array([float(z.get("t_init_c", 21.0)) for z in zones]),
        c_j_per_k=rho * cp * vol,
        g_flow=np.array([rho * cp * float(z["airflow_m3_per_h"]) / 3600.0 for z in zones]),
        g_fac=g_fac,
        g_walls=g_walls,
        g_bnd=g_bnd,
        q_bnd=q_bnd,
        gains=[z.get("gains_w", 0.0) for z in zones],
        occupant_gain_w=np.array([float(z.get("occupant_gain_w", 0.0)) for z in zones]),
        occupancy=[z.get("occupancy", 0.0) for z in zones],
        t_out=doc["weather"]["t_out_c"],
        outdoor_steps=steps,
        windows=windows,
    )


# --- the plant on the bus ---------------------------------------------------------------------------


@dataclass
class Row:
    k: int
    t_room_c: list[float]
    t_out_c: float
    t_supply_c: list[float]
    v: list[float]
    mode: list[str]
    forecast: list[float]

    def wire(self, order: list[int]) -> list[Any]:
        def o(x: list[Any]) -> list[Any]:
            return [x[i] for i in order]

        return [
            self.k,
            o(self.t_room_c),
            self.t_out_c,
            o(self.t_supply_c),
            o(self.v),
            o(self.mode),
            self.forecast,
        ]


class DocsOnlyPlant:
    """The plant: ``run(n_steps)`` steps in lockstep, each waiting up to ``deadline_s`` for commands."""

    def __init__(
        self,
        toml_text: str,
        building: str,
        connect: str,
        *,
        deadline_s: float = 5.0,
        history_steps: int = 256,
        order: list[int] | None = None,
    ) -> None:
        self.toml_text = toml_text
        self.model = load_model(toml_text)
        self.b = building
        self.deadline_s = deadline_s
        self.history_steps = history_steps
        self.run_id = random.randrange(1, 2**53)
        n = len(self.model.zones)
        self.order = list(range(n)) if order is None else list(order)  # the zones' order on the wire
        if sorted(self.order) != list(range(n)):
            raise ValueError(f"order must be a permutation of 0 … {n - 1}, got {order}")
        self.wire_zones = [self.model.zones[i] for i in self.order]
        self.t_room = self.model.t_init_c.copy()  # T(k) of the next step to run
        self.k_next = 0
        self.rows: list[Row] = []  # every step (the test's record)
        self.failsafe: dict[str, int] = dict.fromkeys(self.model.zones, 0)
        self.dropped: dict[str, int] = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._open_k = -1
        self._got: dict[str, list[Any]] = {}
        self._last: dict[str, list[Any]] = {}
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", "1000")
        self.session = zenoh.open(conf)
        s = self.session
        self._pub_state = s.declare_publisher(
            f"zonempc/{building}/plant/state",
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA,
            express=True,
        )
        self._subs = [s.declare_subscriber(f"zonempc/{building}/zone/*/command", self._on_command)]
        self._qs = [
            s.declare_queryable(f"zonempc/{building}/scenario", self._on_scenario),
            s.declare_queryable(f"zonempc/{building}/plant/history", self._on_history),
        ]
        self._token = s.liveliness().declare_token(f"zonempc/{building}/alive/plant/docs-only")

    def close(self) -> None:
        self._token.undeclare()
        self.session.close()

    # callbacks (Zenoh threads)
    def _drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def _on_command(self, sample: zenoh.Sample) -> None:
        key_zone = str(sample.key_expr).split("/")[-2]
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes())
            if not isinstance(msg, list) or len(msg) < 14 or msg[0] != TAG_COMMAND:
                raise ValueError
            run, zone, k, t_supply = msg[1], msg[2], msg[3], msg[4]
            if not isinstance(k, int) or not isinstance(t_supply, (int, float)):
                raise ValueError
            if isinstance(t_supply, bool) or not math.isfinite(t_supply):
                raise ValueError
        except Exception:
            with self._lock:
                self._drop("bad command")
            return
        with self._cond:
            if zone != key_zone or zone not in self.failsafe:
                self._drop("foreign")
            elif run != self.run_id:
                self._drop("other run")
            elif k < self._open_k:
                self._drop("late")
            elif k > self._open_k:
                self._drop("foreign")
            elif zone in self._got:
                self._drop("duplicate")
            else:
                self._got[zone] = msg
                self._cond.notify_all()

    def _on_scenario(self, query: zenoh.Query) -> None:
        reply = [TAG_SCENARIO, self.model.name, self.toml_text]  # `source` (optional) left out
        query.reply(f"zonempc/{self.b}/scenario", msgpack.packb(reply))

    def _on_history(self, query: zenoh.Query) -> None:
        params = str(query.parameters)
        since = 0
        for part in params.split(";"):
            name, _, value = part.partition("=")
            if name == "since":
                if not value.isdigit():
                    query.reply_err(msgpack.packb(f"since must be a decimal integer >= 0, got {value!r}"))
                    return
                since = int(value)
        with self._lock:
            keep = self.rows[-self.history_steps :]
            rows = [r.wire(self.order) for r in keep if r.k >= since][:HISTORY_ROWS_PER_REPLY]
        query.reply(
            f"zonempc/{self.b}/plant/history",
            msgpack.packb([TAG_HISTORY, self.run_id, self.wire_zones, rows]),
        )

    def state_message(self, k: int, t_room: np.ndarray, fc: list[float]) -> list[Any]:
        """``State(k)`` as a msgpack array (the simulator's time: ``t_s = k · dt_s``)."""
        wire_t = [float(t_room[i]) for i in self.order]
        return [TAG_STATE, self.run_id, k, k * self.model.dt_s, self.wire_zones, wire_t, fc]

    # the lockstep (caller's thread)
    def run(self, n_steps: int) -> None:
        """Run the steps ``k_next … k_next + n_steps − 1`` (a successor plant may take over ``rows``,
        ``t_room`` and ``k_next`` of another: a restart with a new run id)."""
        m = self.model
        t_room = self.t_room
        for k in range(self.k_next, self.k_next + n_steps):
            fc = m.forecast_at(k)
            with self._cond:
                self._open_k = k
                self._got = {}
            self._pub_state.put(msgpack.packb(self.state_message(k, t_room, fc)))
            t_end = time.monotonic() + self.deadline_s
            with self._cond:
                while len(self._got) < len(m.zones):
                    rem = t_end - time.monotonic()
                    if rem <= 0:
                        break
                    self._cond.wait(rem)
                got = dict(self._got)
                self._open_k = k + 1  # closed: anything for k is late from now on
            t_supply, v, mode = [], [], []
            for i, z in enumerate(m.zones):
                if z in got:
                    c = got[z]
                    self._last[z] = c
                    t_supply.append(float(c[4]))
                    v.append(float(c[5]))
                    mode.append(str(c[6]))
                else:
                    self.failsafe[z] += 1
                    last = self._last.get(z)
                    tu = float(last[4]) if last is not None else float(t_room[i])  # never commanded: Tu = T
                    t_supply.append(tu)
                    v.append(float(last[5]) if last is not None else tu)
                    mode.append("failsafe")
            row = Row(k, t_room.tolist(), fc[0], t_supply, v, mode, fc)
            with self._lock:
                self.rows.append(row)
            t_room = m.step(k, t_room, np.array(t_supply))
            self.t_room, self.k_next = t_room, k + 1
