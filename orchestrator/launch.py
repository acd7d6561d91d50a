"""Spawning, watching and stopping the node processes (subprocess only: never fork after a Zenoh
session is open, zenoh-notes §7.2).

Every child runs ``python -m <module> ...`` in its own session and process group
(``start_new_session=True``), with stdout and stderr going to a log file (never a PIPE: a full pipe
blocks the child). ``stop_group`` sends a signal to the whole group, waits, then SIGKILLs it.

A child's own session keeps a Ctrl-C in the terminal from reaching it behind the orchestrator's back,
but it also means nothing stops it when the orchestrator dies without cleaning up (SIGKILL, the OOM
killer). So on Linux every child is given a parent-death signal: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``
in the child between fork and exec (``preexec_fn``), and it exits at once if the orchestrator is
already gone by then. The nodes take SIGTERM as a clean stop (the plant writes its results), so an
orchestrator killed mid-run leaves no process behind and the steps done on disk. The signal is tied
to the *thread* that spawned the child: spawn from the thread that lives as long as the run (the
main thread, as ``run_distributed`` does). Why ``preexec_fn`` is safe here although Zenoh's threads
are running: the function is prepared before the fork (``ctypes`` loaded, ``prctl`` looked up), and
the child runs only two system calls (``prctl``, ``getppid``) — no import, no lock, no allocation
outside the interpreter's own. A node started by hand (``zonempc zone …``) has no parent-death signal
and runs until stopped. Elsewhere than Linux the children are not tied to the orchestrator.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import typer
import zenoh

from building.scenario import Scenario
from building.transport import acl_audit, bus
from building.transport.credentials import Credentials, host_node, zone_node
from building.wire import keys
from building.wire.messages import MessageError, State
from orchestrator.results import controller_meta, start_run

__all__ = [
    "ENERGYPLUS_RSS_MB",
    "LEAF_NICE",
    "Child",
    "RunError",
    "die_with_parent",
    "run_distributed",
    "spawn",
    "stop_all",
    "stop_group",
    "tail",
    "zone_hosts",
    "zone_niceness",
]


@dataclass
class Child:
    """A spawned node: its name (``plant``, ``zone west``, ...), process and log file."""

    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    argv: list[str]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def describe(self) -> str:
        rc = self.proc.poll()
        state = "running" if rc is None else f"exit code {rc}"
        return f"{self.name} (pid {self.pid}, {state}, log {self.log_path})"


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _load_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


_PRCTL: Final = _load_prctl()


def die_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` giving the child ``sig`` when this thread (the parent) ends (Linux), or None.

    Made in the parent; in the child it only calls ``prctl`` and ``getppid``: if the parent died
    before the ``prctl``, the child exits (code 1) rather than run unwatched.
    """
    prctl = _PRCTL
    if prctl is None:
        return None
    parent, signum = os.getpid(), int(sig)

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


def spawn(
    name: str,
    module: str,
    args: Iterable[str],
    log_path: Path,
    env: Mapping[str, str] | None = None,
    *,
    tie_to_parent: bool = True,
) -> Child:
    """Start ``python -m module args...`` in a new process group, output to ``log_path``.

    ``tie_to_parent``: the child gets SIGTERM when the calling thread ends (``die_with_parent``; Linux).
    """
    argv = [sys.executable, "-m", module, *args]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("wb") as log:  # the child keeps its own copy of the descriptor
        proc = subprocess.Popen(
            argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=dict(env) if env is not None else None,
            preexec_fn=die_with_parent() if tie_to_parent else None,
        )
    return Child(name, proc, log_path, argv)


def _killpg(pid: int, sig: int) -> bool:
    try:
        os.killpg(pid, sig)
        return True
    except (ProcessLookupError, PermissionError):
        return False


def stop_group(
    proc: subprocess.Popen[bytes], first: int | None = signal.SIGINT, grace_s: float = 5.0
) -> int | None:
    """Stop ``proc``'s process group: ``first`` signal (None: already sent), wait ``grace_s``, SIGKILL.

    Returns the exit code (negative: killed by that signal). The group is SIGKILLed at the end in
    any case, so nothing of it is left behind.
    """
    if proc.poll() is None:
        if first is not None:
            _killpg(proc.pid, first)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            _killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    _killpg(proc.pid, signal.SIGKILL)  # descendants, if any
    return proc.returncode


def stop_all(children: Iterable[Child], first: int = signal.SIGINT, grace_s: float = 5.0) -> None:
    """Signal every child's group at once, then wait for each (SIGKILL after ``grace_s``)."""
    kids = list(children)
    for c in kids:
        if c.proc.poll() is None:
            _killpg(c.pid, first)
    for c in kids:  # one signal each: a second SIGINT would interrupt a child's clean-up
        stop_group(c.proc, first=None, grace_s=grace_s)


def tail(path: Path, n: int = 15) -> str:
    """The last ``n`` lines of a log file (for error messages)."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


class RunError(RuntimeError):
    """A distributed run failed (a child died or never came up)."""


def _child_error(c: Child, what: str) -> RunError:
    return RunError(f"{what}: {c.describe()}\n--- last lines of {c.log_path} ---\n{tail(c.log_path)}")


class _Run:
    def __init__(self, scn: Scenario, out: Path, building: str) -> None:
        self.scn = scn
        self.out = out
        self.b = building
        self.children: list[Child] = []
        self.plant: Child | None = None
        self.zones: dict[str, Child] = {}

    def check_children(self, keep_going: bool) -> None:
        for c in self.children:
            rc = c.proc.poll()
            if rc is None or (c is self.plant and rc == 0):
                continue
            if c is not self.plant and keep_going:
                if not getattr(c, "_reported", False):
                    typer.echo(f"warning: {c.describe()} died; the plant holds its command", err=True)
                    c._reported = True  # type: ignore[attr-defined]
                continue
            raise _child_error(c, "a node died")


# With the router embedded here (loopback), the plant and the zones join it as *peers* that also
# listen on an ephemeral loopback port: the router's gossip makes them connect to each other, so a
# State, Plan or Command goes straight from its publisher to its subscribers (one hop instead of two
# through the router, and no routing work in this process). The router stays the rendezvous point
# (and what a restarted zone or a test client connects to).
#
# Secure (``creds``, the default of ``zonempc run``): every link is mutual TLS with the building's
# certificates and every node applies the building's access control to every link
# (building.transport.credentials), the direct peer links included; the embedded router runs as the
# ``router`` node (it forwards the others' traffic), an orchestrator that joins an existing router as
# the ``orchestrator`` node (it may publish nothing). The children get the endpoint and the
# credentials directory in their environment (``ZONEMPC_CONNECT``, ``ZONEMPC_KEYS``), not on their
# command lines; key files are readable by their owner only.
def _access_denied(
    plant: dict[str, Any], zones: dict[str, dict[str, Any]], hosts: Mapping[str, Sequence[str]]
) -> dict[str, Any]:
    """What each node's access control refused, by node then certificate subject (``acl_audit``):
    the embedded router (this process, when it counts: the ``zonempc run`` CLI), the plant, each zone or
    zone host; a node that did not count (or wrote no statistics) is left out."""
    res: dict[str, Any] = {}
    own = acl_audit.denials()
    if own is not None:
        res["router"] = own
    if plant.get("access_denied") is not None:
        res["plant"] = plant["access_denied"]
    node_of = {z: host_node(h) for h, group in hosts.items() for z in group}
    for z, s in zones.items():
        if s.get("access_denied") is not None:
            res[node_of.get(z, zone_node(z))] = s["access_denied"]
    return res


def _peer_args(secure: bool) -> list[str]:
    return ["--listen", f"{'tls' if secure else 'tcp'}/127.0.0.1:0"]


def _session_config(
    connect: list[str], zenoh_config: Path | None, creds: Credentials | None
) -> tuple[zenoh.Config, str, bool]:
    """This process's session config, the endpoint the nodes connect to, and whether it embeds it."""
    eps = [e for item in connect for e in bus.split_endpoints(item)]
    if eps:
        cfg = bus.make_config(mode="client", connect=eps, config_file=zenoh_config)
        bus.apply_security(cfg, creds, "orchestrator", None, insecure=True)
        return cfg, ",".join(eps), False
    ep = f"{'tls' if creds else 'tcp'}/127.0.0.1:{bus.free_tcp_port()}"
    cfg = bus.make_config(mode="router", listen=[ep], config_file=zenoh_config)
    bus.apply_security(cfg, creds, "router", None, insecure=False)
    return cfg, ep, True


LEAF_NICE = 5
"""Niceness ``zonempc run`` gives to the zones that are not hubs (see ``zone_niceness``)."""


def zone_niceness(scn: Scenario) -> dict[str, int]:
    """Unix niceness of each zone process in a one-machine run: 0 for the hubs (the zones with the
    most neighbours), ``LEAF_NICE`` for the others.

    Every step the hub waits for all its neighbours' plans and they all wait for the hub's, so on a
    machine with fewer cores than nodes the hub should get a core first: measured on two cores for the
    default building (central hub, five leaves), 948 against 884 steps/s on average of four and five
    alternating runs (``benchmarks/distributed_step.py``).
    """
    n_nb = {z: len(scn.neighbours(z)) for z in scn.zone_names}
    top = max(n_nb.values(), default=0)
    return {z: 0 if n == top else LEAF_NICE for z, n in n_nb.items()}


NODE_RSS_MB = 120.0
"""Resident memory of one node process (a zone or the plant) budgeted by ``zonempc run`` [MB]: measured
76–108 MB per zone and 110–118 MB for the plant of a 6-zone building (benchmarks/soak.py)."""


def _weather_beside(scn: Scenario, out: Path) -> None:
    """A scenario run from its copy in ``out`` finds a weather file given relative to its own file:
    the file is copied to the same relative place in ``out`` (never outside it)."""
    if scn.t_out_c.kind not in ("epw", "unread") or scn.source.startswith("builtin:"):
        return
    try:  # the name as the scenario's text gives it (the profile holds the path it was read from)
        file = tomllib.loads(scn.text)["weather"]["t_out_c"]["file"]
    except (tomllib.TOMLDecodeError, KeyError, TypeError):
        return
    if not isinstance(file, str) or Path(file).is_absolute():
        return
    there = Path(scn.source).parent / file
    here = (out / file).resolve()
    if there.is_file() and here.is_relative_to(out.resolve()) and not here.exists():
        here.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(there, here)


def zone_hosts(zones: Sequence[str], per_process: int) -> dict[str, list[str]]:
    """The zone hosts of ``zonempc run --zones-per-process N``: ``h1``, ``h2``, … with N zones each
    (the last may have fewer), in scenario order; none for N <= 1 (one process per zone)."""
    if per_process <= 1:
        return {}
    return {
        f"h{i // per_process + 1}": list(zones[i : i + per_process])
        for i in range(0, len(zones), per_process)
    }


def available_mb(
    meminfo: Path = Path("/proc/meminfo"),
    cgroup: Path = Path("/proc/self/cgroup"),
    root: Path = Path("/sys/fs/cgroup"),
) -> float | None:
    """Memory available to this process [MB]: ``MemAvailable``, or less where a cgroup (v2) limit
    (``memory.max`` minus ``memory.current``) is lower; None where neither can be read (not Linux)."""
    avail = None
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = float(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        avail = None
    limit = _cgroup_free_mb(cgroup, root)
    if limit is not None:
        avail = limit if avail is None else min(avail, limit)
    return avail


def _cgroup_free_mb(cgroup: Path, root: Path = Path("/sys/fs/cgroup")) -> float | None:
    """This process's cgroup memory limit minus its use [MB] (v2 ``0::/path``: ``memory.max`` and
    ``memory.current``; v1 ``N:memory:/path``: ``memory.limit_in_bytes`` and ``memory.usage_in_bytes``);
    None if there is no limit or it cannot be read."""
    try:
        lines = cgroup.read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        _, controllers, rel = line.split(":", 2)
        if controllers == "":  # v2
            base, cap_f, use_f = root / rel.lstrip("/"), "memory.max", "memory.current"
        elif "memory" in controllers.split(","):  # v1
            base = root / "memory" / rel.lstrip("/")
            cap_f, use_f = "memory.limit_in_bytes", "memory.usage_in_bytes"
        else:
            continue
        try:
            cap = (base / cap_f).read_text().strip()
            if cap == "max" or float(cap) >= 2**60:  # unlimited
                continue
            return (float(cap) - float((base / use_f).read_text())) / 2**20
        except (OSError, ValueError):
            continue
    return None


ZONE_IN_HOST_MB = 5.0
"""Resident memory budgeted per zone of a zone host beyond the host's own process [MB]."""

ENERGYPLUS_RSS_MB = 320.0
"""Resident memory of the plant's EnergyPlus worker [MB] (312 MB measured for the small office,
``plant.json`` ``engine.worker_peak_rss_mb``)."""


def memory_problem(
    n_zones: int,
    avail_mb: float | None,
    per_node_mb: float = NODE_RSS_MB,
    zones_per_process: int = 1,
    extra_mb: float = 0.0,
) -> str | None:
    """Why the processes of ``zonempc run`` (the plant and one per zone, or one per zone host of
    ``zones_per_process`` zones, and ``extra_mb`` more: an EnergyPlus worker) would not fit in
    ``avail_mb``; None if they fit or the memory is unknown. One line."""
    per = max(1, zones_per_process)
    n_procs = -(-n_zones // per)
    need_mb = (n_procs + 1) * per_node_mb + (n_zones * ZONE_IN_HOST_MB if per > 1 else 0.0) + extra_mb
    if avail_mb is None or need_mb <= avail_mb:
        return None
    more = f" and {extra_mb:g} MB for EnergyPlus" if extra_mb else ""
    if per > 1:
        return (
            f"{n_zones} zones in {n_procs} zone hosts need about {need_mb / 1024:.1f} GB here{more}"
            f" but {avail_mb / 1024:.1f} GB is available: put more zones in a host (--zones-per-process),"
            " run them on several hosts (docs/deployment.md) or pass --ignore-memory"
        )
    fits = max(0, int((avail_mb - extra_mb) // per_node_mb) - 1)
    return (
        f"{n_zones} zones need about {need_mb / 1024:.1f} GB here (one process per zone and the plant,"
        f" ~{per_node_mb:g} MB each{more}) but {avail_mb / 1024:.1f} GB is available: about {fits} zones fit;"
        " run several zones per process (--zones-per-process), the zones on several hosts"
        " (docs/deployment.md), or pass --ignore-memory"
    )


def run_distributed(
    scn: Scenario,
    out: Path,
    *,
    building: str,
    connect: Sequence[str] = (),
    deadline_s: float = 2.0,
    realtime: bool = False,
    speed: float = 1.0,
    wait_s: float = 60.0,
    keep_going: bool = False,
    zenoh_config: Path | None = None,
    make_progress: Callable[[], Callable[[int], None]] | None = None,
    log_level: str = "INFO",
    creds: Credentials | None = None,
    zones_per_process: int = 1,
) -> dict[str, Any]:
    """Run ``scn`` as separate processes; return the run metadata (KPIs are written by the caller).

    ``creds``: the building's credentials (secure: mutual TLS and access control on every link);
    None: plain TCP on loopback (``--insecure``). ``zones_per_process`` > 1: the zones run in zone
    hosts of that many (``zone_hosts``; secure: ``creds`` must have those hosts)."""
    out.mkdir(parents=True, exist_ok=True)
    copy = out / "scenario.toml"
    copy.write_text(scn.text)  # the record of the run
    # the plant reads the original file, so paths inside it (a weather file) resolve as for simulate;
    # a built-in goes by name; a scenario made in code (no file, or one derived from a file: identify's
    # experiment, --models) by the copy, with its weather file copied beside it
    src = scn.source
    if src.startswith("builtin:"):
        scn_arg = src.removeprefix("builtin:")
    elif Path(src).is_file() and Path(src).read_text() == scn.text:
        scn_arg = str(Path(src).resolve())
    else:
        scn_arg = str(copy)
        _weather_beside(scn, out)
    cfg, endpoint, embedded = _session_config(list(connect), zenoh_config, creds)
    peer_args = _peer_args(creds is not None) if embedded else []
    run_meta = {
        "command": "run",
        **controller_meta(scn),
        "distributed": True,
        "endpoint": endpoint,
        "building": building,
        "secure": creds is not None,
        "mode": "realtime" if realtime else "lockstep",
        "speed": speed if realtime else None,
        "deadline_s": deadline_s,
        "zones_per_process": zones_per_process,
    }
    start_run(out, scn, run_meta)  # what ran, should the run never finish (results.start_run)
    r = _Run(scn, out, building)
    events: queue.Queue[bus.QueueItem] = queue.Queue()
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if k not in (bus.ENV_CONNECT, bus.ENV_LISTEN, bus.ENV_KEYS)}
    env[bus.ENV_CONNECT] = endpoint
    if creds is not None:
        env[bus.ENV_KEYS] = str(creds.directory.resolve())
    period = scn.dt_s / speed
    # a zone waits for a late neighbour's plan at most half the plant's deadline, so that its command
    # (with the neighbour's older plan) still reaches the plant in time
    zone_deadline = min(deadline_s, 0.4 * period) if realtime else 0.5 * deadline_s
    with bus.open_session(cfg) as session:
        bus.subscribe_liveliness_queue(session, keys.all_alive(building), events, "alive")
        # progress only: without a progress line, do not make the plant send every State here too
        states = (
            session.declare_subscriber(keys.plant_state(building), zenoh.handlers.RingChannel(1))
            if make_progress is not None
            else None
        )
        token = bus.declare_alive(session, building, "orchestrator", "run")
        try:
            plant_args = [scn_arg, "--building", building, "--out", str(out)]
            plant_args += ["--out-exists-ok"]  # out holds scenario.toml, run.json and logs/ already
            plant_args += [
                "--deadline-s",
                str(deadline_s),
                "--wait-zones",
                str(wait_s),
                "--log-level",
                log_level,
            ]
            if realtime:
                plant_args += ["--realtime", "--speed", str(speed)]
            if embedded:
                plant_args += ["--mode", "peer", *peer_args]
            r.plant = spawn("plant", "plant_sim", plant_args, out / "logs" / "plant.log", env)
            r.children.append(r.plant)
            niceness = zone_niceness(scn)
            for h, group in zone_hosts(scn.zone_names, zones_per_process).items():
                args = [*group, "--host", h, "--building", building, "--deadline-s", str(zone_deadline)]
                args += ["--stats-dir", str(out / "logs"), "--log-level", log_level, *peer_args]
                c = spawn(f"zones {h}", "zone_controller.zones", args, out / "logs" / f"zones-{h}.log", env)
                r.zones.update(dict.fromkeys(group, c))
                r.children.append(c)
            for z in scn.zone_names if zones_per_process <= 1 else ():
                args = [z, "--building", building, "--deadline-s", str(zone_deadline)]
                if niceness[z]:
                    args += ["--nice", str(niceness[z])]
                args += [
                    "--stats",
                    str(out / "logs" / f"zone-{z}.json"),
                    "--log-level",
                    log_level,
                    *peer_args,
                ]
                c = spawn(f"zone {z}", "zone_controller", args, out / "logs" / f"zone-{z}.log", env)
                r.zones[z] = c
                r.children.append(c)
            # wait for every token (events, not sleeps), watching the children meanwhile
            want = {keys.alive(building, "plant", "sim")} | {keys.alive(building, "zone", z) for z in r.zones}
            alive: set[str] = set()
            t_end = time.monotonic() + wait_s
            while not want <= alive:
                r.check_children(keep_going=False)
                if time.monotonic() > t_end:
                    missing = sorted(want - alive)
                    who = [
                        c for c in r.children if any(m.endswith("/" + c.name.split()[-1]) for m in missing)
                    ]
                    lines = "\n".join("  " + c.describe() for c in who) or "  " + ", ".join(missing)
                    raise RunError(f"not up after {wait_s:g} s:\n{lines}")
                try:
                    _, key, state = events.get(timeout=0.2)
                except queue.Empty:
                    continue
                (alive.add if state == bus.ALIVE else alive.discard)(key)
            t_up = time.perf_counter() - t0
            progress = make_progress() if make_progress is not None else None
            # the run: progress from the newest State, until the plant exits
            while r.plant.proc.poll() is None:
                r.check_children(keep_going)
                with contextlib.suppress(subprocess.TimeoutExpired):  # then update the progress line
                    r.plant.proc.wait(timeout=0.2)
                sample = states.try_recv() if states is not None else None
                if sample is not None and progress is not None:
                    with contextlib.suppress(MessageError):
                        progress(State.from_bytes(sample.payload.to_bytes()).k + 1)
            if r.plant.proc.returncode != 0:
                raise _child_error(r.plant, "the plant failed")
            if progress is not None:
                progress(scn.n_steps)
            r.check_children(keep_going)
        finally:
            stop_all(r.children, signal.SIGINT, grace_s=5.0)
            del token
    zone_stats = {}
    for z in r.zones:
        f = out / "logs" / f"zone-{z}.json"
        if f.is_file():
            zone_stats[z] = json.loads(f.read_text())
    drops_path = out / "drops.json"
    drops = json.loads(drops_path.read_text()) if drops_path.is_file() else {}
    drops["zones"] = {z: s.get("drops", {}) for z, s in zone_stats.items()}
    plant_stats = json.loads((out / "plant.json").read_text()) if (out / "plant.json").is_file() else {}
    if creds is not None:
        hosts = zone_hosts(scn.zone_names, zones_per_process)
        drops["access_denied"] = _access_denied(plant_stats, zone_stats, hosts)
    drops_path.write_text(json.dumps(drops, indent=2) + "\n")
    return {
        **run_meta,
        "finished": True,
        "startup_s": t_up,
        "wall_s": time.perf_counter() - t0,
        "plant": plant_stats,
        "zones": zone_stats,
    }
