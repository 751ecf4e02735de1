"""Run the whole system on one rendered drive: every driver and service as its own process, `sim play` as
the clock, the tracker writing a fresh queue; then read what each pipeline found.

Used by `pothole demo` and `pothole eval --drives`. A run gets its own copy of the vehicle config moved to free
loopback ports and to its own folder, so runs never collide with each other or with a vehicle's processes.
Found potholes: `both` is the real tracker's queue; `fusion` and `mono` come from replaying what the tracker
received (fixes, speeds, observations, recorded on the bus during the drive) through the same tracker engine
with one pipeline's observations only.

Real time: every process's last Health (its final counters) and the CPUs its threads were allowed are recorded
(tools/sim/health_record.py) into ``info["realtime"]`` (tools/sim/realtime.py) and ``info["affinity"]``. With
``cpus`` (`--cpus N`, tools/sim/cpu_limit.py) every vehicle process, the camera driver that `sim play` starts
included, is confined to those CPUs from before it starts, and `sim play` to the others; with ``hog`` a
busy loop per vehicle CPU runs beside them from the drive's start until the last process has stopped
(tools/sim/hog.py). After the drive the run waits (at most ``CATCH_UP_MAX_S``) until fusion has worked
through every sweep that reached it before stopping the drivers, so a slow computer shows as lag, and a sweep
counts as dropped only when it was really lost.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import signal
import socket
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from edge import keys
from edge.bus import Bus
from edge.config import Config, load_config, shipped_config_path
from edge.messages import Health, Message
from edge.priority import nice_in_child
from edge.processes import STOP_DRIVERS, STOP_SERVICES, STOP_TRACKER, lookup, processes
from tools.net import free_port
from tools.sim import bus_record
from tools.sim.cpu_limit import available_cpus, confine, cpus_allowed, format_cpus
from tools.sim.found import found_from_queue, track_offline
from tools.sim.health_record import HealthRecorder
from tools.sim.hog import start_hogs, stop_hogs
from tools.sim.realtime import FUSION, VELODYNE_PREFIX, drive_realtime

log = logging.getLogger("tools.sim.system_run")

PIPELINES = ("fusion", "mono", "both")
START_TIMEOUT_S = 30.0
START_PER_PROCESS_S = 15.0  # under a CPU limit the processes start one after another on the CPUs they share
SETTLE_S = 1.5
CATCH_UP_MAX_S = 30.0
STABLE_S = 1.5  # counters unchanged this long (the health messages come at 1 Hz): nothing more is coming
FINAL_HEALTH_WAIT_S = 3.0
HOG_MAX_S = 1800.0  # a hog's own bound; the run stops it once the last process has stopped
PLAYED_BY_SIM = ("camera",)  # the kinds `sim play` starts itself
STOP_STAGES = (STOP_DRIVERS, STOP_SERVICES, STOP_TRACKER)


def module_exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def isolated_config(base: str | None, folder: Path) -> Path:
    """A copy of the vehicle config on free loopback ports, with its run folder and queue in ``folder``."""
    raw = tomllib.loads(Path(base or shipped_config_path()).read_text(encoding="utf-8"))
    folder.mkdir(parents=True, exist_ok=True)
    for proc in raw["bus"]["endpoints"]:
        raw["bus"]["endpoints"][proc] = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    for lidar in raw.get("lidar", {}).values():
        lidar["host"] = "127.0.0.1"
        lidar["data_port"] = free_port(socket.SOCK_DGRAM)
        lidar["position_port"] = free_port(socket.SOCK_DGRAM)
    run = folder / "run"
    run.mkdir(exist_ok=True)
    for cam in raw.get("camera", {}).values():
        cam["source"] = str(run / "camera.avi")
    for g in raw.get("gnss", {}).values():
        g["port"] = str(run / "gps")
    for c in raw.get("can", {}).values():
        if c.get("interface") == "slcan":
            c["channel"] = str(run / "can")
    raw.setdefault("sim", {})["run_dir"] = str(run)
    raw["queue"]["path"] = str(folder / "queue.sqlite")
    path = folder / "vehicle.toml"
    path.write_text(tomli_w.dumps(raw), encoding="utf-8")
    load_config(path)
    return path


@dataclass
class Started:
    name: str
    popen: subprocess.Popen[bytes]


@dataclass
class RunResult:
    folder: Path
    queue: Path
    found: dict[str, list[dict[str, Any]] | None]
    info: dict[str, Any] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)  # what bus.rec holds: the tracker's inputs in order


def _processes(cfg: Config) -> list[tuple[str, list[str]]]:
    """(process name, pothole argv) for everything this checkout can run for this vehicle, in start order;
    not the camera drivers, which `sim play` starts itself (each with the --epoch-ns of its video)."""
    return [
        (p.name, p.argv) for p in processes(cfg) if p.kind.kind not in PLAYED_BY_SIM and module_exists(p.kind.module)
    ]


def _stop(procs: list[Started], grace_s: float = 8.0) -> dict[str, int]:
    for p in procs:
        if p.popen.poll() is None:
            p.popen.send_signal(signal.SIGTERM)
    codes: dict[str, int] = {}
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            codes[p.name] = p.popen.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop: killing", p.name)
            p.popen.kill()
            codes[p.name] = p.popen.wait(5)
    return codes


def start_timeout_s(processes: int, cpus: frozenset[int] | None) -> float:
    """How long the processes may take to come up: START_TIMEOUT_S, more when they share fewer CPUs."""
    if cpus is None:
        return START_TIMEOUT_S
    return max(START_TIMEOUT_S, START_PER_PROCESS_S * processes / len(cpus))


def sweeps_settled(last: Mapping[str, Health], history: dict[str, tuple[int, float]], now: float) -> bool | None:
    """Whether fusion has worked through every sweep that reached it and no more are coming: the Velodyne
    drivers' ``published`` and fusion's ``received`` unchanged for STABLE_S, and fusion's processed + dropped +
    shed at least its received. None when they report no counters (nothing to wait for). ``history`` keeps,
    per counter, its last value and since when it has held it."""
    rt = drive_realtime([], last)
    fusion = rt.get(FUSION)
    lidars = {n: r for n, r in rt.items() if n.startswith(VELODYNE_PREFIX)}
    if fusion is None or not lidars or any(r is None for r in lidars.values()):
        return None
    counters = {f"{n}.published": int(r["published"]) for n, r in lidars.items() if r is not None}
    counters[f"{FUSION}.received"] = int(fusion["received"])
    stable = True
    for key, value in counters.items():
        old = history.get(key)
        if old is None or old[0] != value:
            history[key] = (value, now)
        stable = stable and now - history[key][1] >= STABLE_S
    handled = int(fusion["processed"]) + int(fusion["dropped"]) + int(fusion["shed"])
    return stable and handled >= int(fusion["received"])


def _catch_up(health: HealthRecorder, max_s: float) -> float | None:
    """Wait until fusion has settled (:func:`sweeps_settled`), at most ``max_s``; the seconds waited, None when
    there was nothing to wait on."""
    t0 = time.monotonic()
    history: dict[str, tuple[int, float]] = {}
    while True:
        now = time.monotonic()
        settled = sweeps_settled(health.latest(), history, now)
        if settled is None:
            return None
        if settled:
            return round(now - t0, 2)
        if now - t0 >= max_s:
            log.warning("fusion had not worked through its sweeps %.0f s after the drive; stopping anyway", max_s)
            return round(now - t0, 2)
        time.sleep(0.25)


def _child_setup(process: str, cpus: frozenset[int] | None) -> Callable[[], None]:
    """What a vehicle process gets between fork and exec: its niceness (the camera services give way to fusion
    as systemd's units do) and, under ``--cpus``, its CPUs; both inherited by every thread it starts."""
    nice = nice_in_child(process)
    limit = confine(cpus)

    def setup() -> None:
        nice()
        if limit is not None:
            limit()

    return setup


def run_system(
    drive: Path,
    folder: Path,
    base_config: str | None,
    rate: float = 1.0,
    cpus: frozenset[int] | None = None,
    hog: bool = False,
) -> RunResult:
    """Play ``drive`` through the whole system; results and logs in ``folder`` (emptied of an old queue).

    ``cpus``: confine every vehicle process to these CPUs (tools/sim/cpu_limit.vehicle_cpus) and `sim play`
    to the others; ``hog``: run a busy loop per vehicle CPU beside them (on all CPUs without ``cpus``)."""
    folder.mkdir(parents=True, exist_ok=True)
    for old in ("queue.sqlite", "queue.sqlite-wal", "queue.sqlite-shm"):
        (folder / old).unlink(missing_ok=True)
    config = isolated_config(base_config, folder)
    cfg = load_config(config)
    logs = folder / "logs"
    logs.mkdir(exist_ok=True)
    queue = folder / "queue.sqlite"
    avail = available_cpus()
    sim_cpus = avail - cpus if cpus is not None else None
    procs: list[Started] = []
    hogs: list[subprocess.Popen[bytes]] = []
    info: dict[str, Any] = {
        "cpus": sorted(cpus) if cpus is not None else None,
        "sim_cpus": sorted(sim_cpus) if sim_cpus is not None else None,
        "hog": hog,
    }
    with Bus(cfg, None) as bus:
        recorder = bus_record.BusRecorder(bus)
        health = HealthRecorder(bus)
        try:
            for name, argv in _processes(cfg):
                f = (logs / f"{name}.log").open("wb")
                cmd = [sys.executable, "-m", "edge", *argv, "--config", str(config)]
                popen = subprocess.Popen(
                    cmd,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=f,
                    preexec_fn=_child_setup(name, cpus),
                )
                procs.append(Started(name, popen))
                f.close()
            want = {keys.liveliness(cfg.vehicle.id, p.name) for p in procs}
            deadline = time.monotonic() + start_timeout_s(len(procs), cpus)
            while want - set(bus.alive(keys.all_liveliness(cfg.vehicle.id), timeout=0.5)):
                if time.monotonic() > deadline or any(p.popen.poll() is not None for p in procs):
                    dead = [p.name for p in procs if p.popen.poll() is not None]
                    raise RuntimeError(f"processes did not come up (exited: {dead}); logs in {logs}")
                time.sleep(0.2)
            time.sleep(SETTLE_S)  # drivers open their devices once their sessions are up
            if hog:
                hogs = start_hogs(cpus if cpus is not None else avail, HOG_MAX_S)
                info["hog_cpus"] = sorted(set().union(*(cpus_allowed(h.pid) or set() for h in hogs)))
            t0 = time.monotonic()
            with (logs / "sim-play.log").open("wb") as f:
                cmd = [sys.executable, "-m", "edge", "sim", "play", str(drive), "--rate", str(rate)]
                if cpus is not None:
                    cmd += ["--driver-cpus", format_cpus(cpus)]  # the camera driver it starts is a vehicle process
                play = subprocess.run(
                    [*cmd, "--config", str(config)],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE,
                    stderr=f,
                    timeout=900,
                    preexec_fn=confine(sim_cpus),
                )
            info["play_rc"] = play.returncode
            info["play_s"] = round(time.monotonic() - t0, 2)
            try:
                played = json.loads(play.stdout.decode().strip().splitlines()[-1])
                info["sent"] = played["sent"]
                info["wall_start_s"] = played.get("wall_start_s")  # drive time 0 on the rebased device clocks
            except (IndexError, json.JSONDecodeError, KeyError):
                info["sent"] = None
            time.sleep(SETTLE_S)  # the last sweeps and frames through the services
            info["caught_up_s"] = _catch_up(health, CATCH_UP_MAX_S)
        finally:
            stage = {p.name: lookup(p.name).kind.stop_stage for p in procs}
            drivers, services, tracker = ([p for p in procs if stage[p.name] == s] for s in STOP_STAGES)
            codes = _stop(drivers)
            codes.update(_stop(services))  # services publish their final observations as they stop
            time.sleep(0.5)
            codes.update(_stop(tracker))  # the tracker makes every open track final and writes it
            info["exit_codes"] = codes
            stop_hogs(hogs)
        reported = set(health.latest()) | {p.name for p in procs}
        missing = health.wait_final(reported, FINAL_HEALTH_WAIT_S)
        if missing:
            log.warning("no stop message (final counters) from %s", ", ".join(missing))
        last, affinity = health.stop()
        messages = recorder.stop()
    info["realtime"] = drive_realtime([p.name for p in procs], last)
    info["affinity"] = affinity
    bus_record.save(messages, folder / "bus.rec")
    info["processes"] = [p.name for p in procs]
    info["recorded"] = {
        t: sum(1 for m in messages if type(m).__name__ == t) for t in ("GnssFix", "VehicleSpeed", "Observation")
    }
    found: dict[str, list[dict[str, Any]] | None] = {}
    observed = {m.pipeline for m in messages if type(m).__name__ == "Observation"}  # type: ignore[attr-defined]
    for pipeline in ("fusion", "mono"):
        running = f"service-{pipeline}" in info["processes"]
        found[pipeline] = track_offline(cfg, messages, {pipeline}) if running else None
        if running and pipeline not in observed:
            log.warning("the %s service ran but published no observation", pipeline)
    found["both"] = found_from_queue(queue) if queue.exists() else None
    for name, items in found.items():
        if items is not None:
            (folder / f"found-{name}.json").write_text(json.dumps(items, indent=1))
    return RunResult(folder, queue, found, info, messages)
