"""The process table (edge/processes.py) against what it describes: the modules, the shipped unit files, the CLI,
the config's process list and the simulated runs."""

from __future__ import annotations

import argparse
import importlib
import re
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from harness import make_config

from edge.cli.main import build_parser
from edge.config import Config, load_config, process_names, shipped_config_path
from edge.priority import nice_of
from edge.processes import (
    DRIVERS,
    KINDS,
    SERVICES,
    Process,
    ProcessKind,
    UnknownProcessError,
    argv_of,
    lookup,
    processes,
    unit_of,
)

UNITS = Path(__file__).resolve().parents[1] / "systemd"
VENV_BIN = "/opt/pothole-edge/venv/bin/pothole"


def unit_value(unit: str, key: str) -> list[str]:
    return re.findall(rf"^{key}=(.*)$", (UNITS / unit).read_text(), flags=re.M)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.kind)
def test_every_module_imports_and_has_run(kind: ProcessKind) -> None:
    module = importlib.import_module(kind.module)
    assert callable(getattr(module, "run", None)), kind.module


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.kind)
def test_every_unit_template_is_shipped_and_runs_its_process(kind: ProcessKind) -> None:
    assert (UNITS / kind.unit).is_file(), kind.unit
    assert kind.unit.endswith("@.service") == kind.per_sensor
    proc = kind.process("%i" if kind.per_sensor else None)
    (exec_start,) = unit_value(kind.unit, "ExecStart")
    assert exec_start.startswith(" ".join([VENV_BIN, *proc.argv]) + " "), exec_start
    assert unit_value(kind.unit, "Type") == (["notify"] if kind.long_running else ["oneshot"])
    nice = unit_value(kind.unit, "Nice")
    assert (int(nice[0]) if nice else 0) == kind.nice == nice_of(proc.name)


def test_every_shipped_service_unit_is_a_row_of_the_table() -> None:
    shipped = {p.name for p in UNITS.glob("*.service")}
    assert shipped == {k.unit for k in KINDS}
    # the package data is the same folder, not a copy
    with resources.as_file(resources.files("edge") / "units") as units:
        assert units.resolve() == UNITS.resolve()
    assert nice_of("service-mono") > 0 and nice_of("service-fusion") == 0


def kind_choices(command: str) -> list[str]:
    parser, _ = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    kind = next(a for a in sub.choices[command]._actions if a.dest == "kind")
    return list(kind.choices or [])


def test_cli_choices_are_the_table_kinds() -> None:
    assert kind_choices("driver") == sorted(DRIVERS) == ["camera", "can", "gps", "velodyne"]
    assert kind_choices("service") == sorted(SERVICES) == ["detector", "fusion", "mono", "tracker"]
    assert all(k.role != "service" for k in KINDS if not k.long_running)  # sync is `pothole sync`, no service


def test_config_sections_exist() -> None:
    fields = Config.__struct_fields__
    for k in KINDS:
        assert k.section in fields, k.section
    cfg = load_config(shipped_config_path())
    for k in DRIVERS.values():
        assert isinstance(getattr(cfg, k.section), dict)


def test_shipped_vehicle_runs_these_in_this_order() -> None:
    cfg = load_config(shipped_config_path())
    assert process_names(cfg) == [
        "driver-velodyne-roof",
        "driver-camera-front",
        "driver-gps-main",
        "driver-can-vehicle",
        "service-fusion",
        "service-mono",
        "service-tracker",
    ]
    assert "service-sync" not in process_names(cfg)  # a oneshot run by its timer, not a process on the bus


def test_switches_and_sensors_decide_what_runs(tmp_path: Path) -> None:
    model = tmp_path / "m.onnx"
    model.write_bytes(b"x")

    def patch(raw: dict[str, Any]) -> None:
        raw["detector"] = {"enabled": True, "model": str(model), "camera": "front"}
        raw["mono"] = {"enabled": False}
        del raw["lidar"]
        raw["fusion"] = {"enabled": False}
        raw["bus"]["endpoints"]["driver-gps-second"] = "tcp/127.0.0.1:2"
        raw["gnss"]["second"] = dict(raw["gnss"]["main"])

    cfg = load_config(make_config(tmp_path, patch))
    assert process_names(cfg) == [
        "driver-camera-front",
        "driver-gps-main",
        "driver-gps-second",
        "driver-can-vehicle",
        "service-detector",
        "service-tracker",
    ]


def test_lookup_argv_and_unit_round_trip() -> None:
    cfg = load_config(shipped_config_path())
    for p in processes(cfg):
        assert lookup(p.name) == p
    assert lookup("driver-gps-main") == Process(DRIVERS["gps"], "main")
    assert argv_of("driver-velodyne-roof") == ["driver", "velodyne", "--name", "roof"]
    assert argv_of("service-fusion") == ["service", "fusion"]
    assert argv_of("service-sync") == ["sync"]
    assert unit_of("driver-gps-main") == "pothole-driver-gps@main.service"
    assert unit_of("driver-can-a-b") == "pothole-driver-can@a-b.service"
    assert unit_of("service-tracker") == "pothole-tracker.service"
    assert lookup("driver-camera-front").kind.kind == "camera"  # not the can driver, whose prefix is close
    for bad in ("driver-velodyne-", "driver-lidar-roof", "service-nope", "service-fusion-x", "tracker"):
        with pytest.raises(UnknownProcessError):
            lookup(bad)
    with pytest.raises(ValueError):
        DRIVERS["gps"].process(None)
    with pytest.raises(ValueError):
        SERVICES["fusion"].process("x")


def test_simulated_run_starts_the_table_less_what_sim_play_starts() -> None:
    from tools.sim.system_run import _processes

    cfg = load_config(shipped_config_path())
    assert _processes(cfg) == [(p.name, p.argv) for p in processes(cfg) if p.kind.kind != "camera"]
    assert [name for name, _ in _processes(cfg)][-1] == "service-tracker"
