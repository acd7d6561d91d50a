"""The EnergyPlus worker process: one simulation, driven step by step over two pipes.

``python -m plant_sim.energyplus.worker run CONFIG.json`` (the configuration written by
``plant_sim.energyplus.engine.EnergyPlusEngine``) converts the IDF to epJSON (``--convert-only``),
sends its path, waits for the path of the model the plant edited from it, and runs that with
``run_energyplus`` in this process's main thread. The callback
``callback_begin_zone_timestep_after_init_heat_balance`` fires
once per zone timestep: during warm-up (``warmup_flag``) it holds each zone near its ``t_init_c``;
outside the weather run period (``kind_of_sim``) it does nothing; in the run period it sends step k
(the room temperatures at t_k, the outdoor temperature and its forecast, the attic) to the plant and
**blocks** until the plant's supply temperatures of step k come back (the lockstep), then sets the
ideal loads' ``Air Temperature`` (clipped to the limits: the override ignores the unit's own) and
``Air Mass Flow Rate`` (constant) actuators. At the end of each zone timestep it sends what the
ideal loads reported for that step (sensible heating and cooling rates, supply temperature).

An exception inside a callback (EnergyPlus would print and swallow it and run on) is sent to the
plant and the simulation stopped (``stop_simulation``). Why a process and not a thread: this
EnergyPlus build crashes its host process (SIGSEGV) on a fatal input error, and a hung simulation can
only be stopped for sure by killing it; the plant then reports the ``eplusout.err`` lines itself.

``python -m plant_sim.energyplus.worker convert IDF DIR``: ``--convert-only`` of ``IDF`` into ``DIR``.

Frames on the pipes: a tag byte, a little-endian uint32 length, the payload (float64 arrays or
UTF-8). Worker → plant: ``M`` (the converted epJSON's path), ``S`` (step: k, weekday, t_room (nz),
t_out, t_attic, forecast (n_fc)), ``H`` (k, heating_w (nz), cooling_w (nz), t_supply_c (nz)), ``E``
(error text), ``D`` (exit code, peak RSS [MB]); with ``free`` (the model's own thermostat, no
lockstep) ``F`` (k, weekday, t_room (nz), t_out) instead of ``S``, and no answer awaited.
Plant → worker: ``R`` (the edited model's path), ``C`` (t_supply_c (nz)), ``X`` (stop).
"""

from __future__ import annotations

import json
import os
import resource
import signal
import struct
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Final

import numpy as np

from plant_sim.energyplus.model import ACTUATOR_COMPONENT, ideal_loads_name

KIND_RUN_PERIOD_WEATHER: Final = 3  # EnergyPlus's KindOfSim::RunPeriodWeather
WARMUP_GAIN: Final = 10.0  # K of supply per K below t_init_c during warm-up
_HEAD: Final = struct.Struct("<cI")


def write_frame(fd: int, tag: bytes, payload: bytes) -> None:
    data = memoryview(_HEAD.pack(tag, len(payload)) + payload)
    while data:
        data = data[os.write(fd, data) :]


def read_exact(fd: int, n: int) -> bytes:
    """``n`` bytes from ``fd`` (blocking); fewer only at end of file."""
    chunks = []
    while n > 0:
        b = os.read(fd, n)
        if not b:
            break
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def floats(*parts: Any) -> bytes:
    return np.concatenate([np.atleast_1d(np.asarray(p, dtype="<f8")) for p in parts]).tobytes()


class Worker:
    def __init__(self, cfg: dict[str, Any]) -> None:
        from pyenergyplus.api import EnergyPlusAPI

        self.cfg = cfg
        self.zones: list[str] = cfg["zones"]
        self.n_steps: int = cfg["n_steps"]
        self.n_fc: int = cfg["n_forecast"]
        self.m = np.array(cfg["mass_flow_kg_per_s"], dtype=float)
        self.lo = np.array(cfg["t_supply_min_c"], dtype=float)
        self.hi = np.array(cfg["t_supply_max_c"], dtype=float)
        self.t_init = np.array(cfg["t_init_c"], dtype=float)
        self.fd_in: int = cfg["fd_in"]
        self.fd_out: int = cfg["fd_out"]
        self.fault: dict[str, Any] = cfg.get("fault") or {}
        self.free: bool = bool(cfg.get("free"))  # the model's own thermostat: no lockstep, no actuators
        self.api = EnergyPlusAPI()
        self.state = self.api.state_manager.new_state()
        self.model = ""
        self.h: dict[str, Any] | None = None
        self.k = 0  # run-period steps begun
        self.stopped = False

    def run(self) -> int:
        """Convert the IDF (``M``: the epJSON's path, or ``E``), wait for the edited model (``R``: its
        path; ``X``: stop), run it."""
        c = self.cfg
        conv = Path(c["convert_dir"])
        rc = convert(c["idf"], str(conv))
        out = conv / (Path(c["idf"]).stem + ".epJSON")
        if rc != 0 or not out.is_file():
            write_frame(self.fd_out, b"E", f"EnergyPlus could not convert {c['idf']} (exit {rc})".encode())
            return 1
        write_frame(self.fd_out, b"M", str(out).encode())
        tag, body = self.read()
        if tag != b"R":
            return 0
        self.model = body.decode()
        api, st = self.api, self.state
        api.runtime.set_console_output_status(st, False)
        x = api.exchange
        for z in self.zones:
            x.request_variable(st, "Zone Mean Air Temperature", z)
            for v in ("Sensible Heating Rate", "Sensible Cooling Rate", "Temperature"):
                x.request_variable(st, f"Zone Ideal Loads Supply Air {v}", ideal_loads_name(z))
        x.request_variable(st, "Site Outdoor Air Drybulb Temperature", "Environment")
        x.request_variable(st, "Zone Mean Air Temperature", "Attic")  # handle -1 if there is none
        api.runtime.callback_begin_zone_timestep_after_init_heat_balance(st, self.on_begin)
        api.runtime.callback_end_zone_timestep_after_zone_reporting(st, self.on_end)
        rc = int(api.runtime.run_energyplus(st, ["-d", c["run_dir"], "-w", c["epw"], self.model]))
        peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # Linux: kB
        write_frame(self.fd_out, b"D", struct.pack("<qd", rc, peak_kb / 1024.0))
        return rc

    def handles(self, st: Any) -> dict[str, Any] | None:
        if self.h is not None:
            return self.h
        x = self.api.exchange
        if not x.api_data_fully_ready(st):
            return None
        names = [ideal_loads_name(z) for z in self.zones]

        def var(name: str, keys: list[str]) -> list[int]:
            return [x.get_variable_handle(st, name, key) for key in keys]

        def act(control: str) -> list[int]:
            return [x.get_actuator_handle(st, ACTUATOR_COMPONENT, control, key) for key in names]

        h: dict[str, Any] = {
            "t": var("Zone Mean Air Temperature", self.zones),
            "heat": var("Zone Ideal Loads Supply Air Sensible Heating Rate", names),
            "cool": var("Zone Ideal Loads Supply Air Sensible Cooling Rate", names),
            "tu_out": var("Zone Ideal Loads Supply Air Temperature", names),
            "tu": act("Air Temperature"),
            "m": act("Air Mass Flow Rate"),
            "t_out": var("Site Outdoor Air Drybulb Temperature", ["Environment"])[0],
            "attic": var("Zone Mean Air Temperature", ["Attic"])[0],
        }
        bad = [
            f"{what} of {z}"
            for what in ("t", "heat", "cool", "tu_out", "tu", "m")
            for z, v in zip(self.zones, h[what], strict=True)
            if v < 0
        ]
        if h["t_out"] < 0:
            bad.append("the outdoor temperature")
        if bad:
            raise RuntimeError(f"EnergyPlus has no handle for {', '.join(bad)}")
        self.h = h
        return h

    def stop(self, st: Any) -> None:
        self.stopped = True
        self.api.runtime.stop_simulation(st)

    def on_begin(self, st: Any) -> None:
        try:
            if self.stopped:
                return
            h = self.handles(st)
            if h is None:
                return
            x = self.api.exchange
            t_room = np.array([x.get_variable_value(st, v) for v in h["t"]])
            if x.warmup_flag(st):  # also in a free run: both start from the same building
                self.set(st, h, self.t_init + WARMUP_GAIN * (self.t_init - t_room))
                return
            if x.kind_of_sim(st) != KIND_RUN_PERIOD_WEATHER:
                return
            k = self.k
            if k >= self.n_steps:  # the run has all its steps: end EnergyPlus here
                self.stop(st)
                return
            self.inject(k)
            t_out = x.get_variable_value(st, h["t_out"])
            if self.free:  # only observed: F (k, weekday, t_room, t_out)
                if k == 0:  # the thermostat takes over from the warm-up's actuators
                    for handle in (*h["tu"], *h["m"]):
                        x.reset_actuator(st, handle)
                write_frame(self.fd_out, b"F", floats(k, x.day_of_week(st), t_room, t_out))
                self.k = k + 1
                return
            attic = x.get_variable_value(st, h["attic"]) if h["attic"] >= 0 else float("nan")
            payload = floats(k, x.day_of_week(st), t_room, t_out, attic, self.forecast(st, t_out))
            write_frame(self.fd_out, b"S", payload)
            tag, body = self.read()
            if tag != b"C":  # X (stop) or the plant went away
                self.stop(st)
                return
            self.set(st, h, np.frombuffer(body, dtype="<f8"))
            self.k = k + 1
        except BaseException as exc:  # EnergyPlus would print and swallow it, and run on
            self.fail(st, exc)

    def on_end(self, st: Any) -> None:
        try:
            h = self.h
            if h is None or self.stopped:
                return
            x = self.api.exchange
            if x.warmup_flag(st) or x.kind_of_sim(st) != KIND_RUN_PERIOD_WEATHER:
                return
            k = self.k - 1  # the step that just ended
            if 0 <= k < self.n_steps:
                vals = [[x.get_variable_value(st, v) for v in h[w]] for w in ("heat", "cool", "tu_out")]
                write_frame(self.fd_out, b"H", floats(k, *vals))
        except BaseException as exc:
            self.fail(st, exc)

    def fail(self, st: Any, exc: BaseException) -> None:
        self.stopped = True
        try:
            write_frame(self.fd_out, b"E", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}".encode())
        finally:
            self.api.runtime.stop_simulation(st)

    def read(self) -> tuple[bytes, bytes]:
        head = read_exact(self.fd_in, _HEAD.size)
        if len(head) < _HEAD.size:
            return b"X", b""
        tag, n = _HEAD.unpack(head)
        return tag, read_exact(self.fd_in, n)

    def set(self, st: Any, h: dict[str, Any], t_supply_c: np.ndarray) -> None:
        x = self.api.exchange
        tu = np.clip(t_supply_c, self.lo, self.hi)
        for ht, hm, t, m in zip(h["tu"], h["m"], tu.tolist(), self.m.tolist(), strict=True):
            x.set_actuator_value(st, ht, t)
            x.set_actuator_value(st, hm, m)

    def forecast(self, st: Any, t_out: float) -> np.ndarray:
        """The outdoor temperature of steps k … k+n_fc−1 from EnergyPlus's weather of today and
        tomorrow (``[0]``: the current step's); beyond tomorrow the last value is held."""
        x = self.api.exchange
        per_hour = x.num_time_steps_in_hour(st)
        cur = x.hour(st) * per_hour + x.zone_time_step_number(st) - 1  # 0 … 24·per_hour − 1
        day = 24 * per_hour
        fc = np.empty(self.n_fc)
        fc[0] = t_out
        for j in range(1, self.n_fc):
            i = cur + j
            if i < day:
                fc[j] = x.today_weather_outdoor_dry_bulb_at_time(st, i // per_hour, i % per_hour + 1)
            elif i < 2 * day:
                i -= day
                fc[j] = x.tomorrow_weather_outdoor_dry_bulb_at_time(st, i // per_hour, i % per_hour + 1)
            else:
                fc[j] = fc[j - 1]
        return fc

    def inject(self, k: int) -> None:
        """Fault injection for the tests (configuration ``fault``: kind, step)."""
        f = self.fault
        if not f or f.get("step") != k:
            return
        if f["kind"] == "raise":
            raise RuntimeError(f"injected fault at step {k}")
        if f["kind"] == "hang":
            time.sleep(3600.0)
        if f["kind"] == "crash":
            os.kill(os.getpid(), signal.SIGSEGV)


def convert(idf: str, out_dir: str) -> int:
    from pyenergyplus.api import EnergyPlusAPI

    api = EnergyPlusAPI()
    st = api.state_manager.new_state()
    try:
        api.runtime.set_console_output_status(st, False)
        return int(api.runtime.run_energyplus(st, ["--convert-only", "-d", out_dir, idf]))
    finally:
        api.state_manager.delete_state(st)


def main(argv: list[str]) -> int:
    if len(argv) == 3 and argv[0] == "convert":
        return convert(argv[1], argv[2])
    if len(argv) == 2 and argv[0] == "run":
        cfg = json.loads(Path(argv[1]).read_text())
        return Worker(cfg).run()
    print("usage: python -m plant_sim.energyplus.worker run CONFIG.json | convert IDF DIR", file=sys.stderr)
    return 2


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the plant stops it (X, or SIGKILL), not a Ctrl-C
    sys.exit(main(sys.argv[1:]))
