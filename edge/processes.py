"""The one table of process kinds: what each driver and service is called, what runs it, how it is started.

A process kind is a sensor driver (one process per sensor in its config section, named
``driver-<kind>-<sensor>``), a service (one process, ``service-<kind>``) or the sync tool (``service-sync``,
a oneshot that systemd's timer starts, never a long-running process on the bus). The config check, the CLI,
the simulated runs, ``pothole install-systemd`` and the CPU priorities all read this table; a new kind is one
row here (plus its module and unit file).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from edge.config.schema import Config

Role = Literal["driver", "service", "tool"]
NAME_FIELD = "{name}"

# When a whole system stops (tools/sim/system_run.py): the drivers first (no new input), then the services
# (which publish their final observations as they stop), then the tracker (which makes every open track final).
STOP_DRIVERS, STOP_SERVICES, STOP_TRACKER = 0, 1, 2


def _has_sensors(section: str) -> Callable[[Config], bool]:
    return lambda cfg: bool(getattr(cfg, section))


def _switched(section: str) -> Callable[[Config], bool]:
    return lambda cfg: bool(getattr(cfg, section).enabled)


def _always(cfg: Config) -> bool:
    return True


@dataclass(frozen=True)
class ProcessKind:
    """One kind of process: its name pattern on the bus, the module whose ``run`` it is, the config section
    it reads, when the config runs it, its niceness and its systemd unit template."""

    kind: str  # the CLI's word for it: `pothole driver velodyne`, `pothole service fusion`, `pothole sync`
    role: Role
    pattern: str  # the process name; a driver's holds {name}, the sensor's name in its section
    module: str
    section: str
    enabled: Callable[[Config], bool]
    unit: str  # the unit template file in systemd/ (a driver's is an instance template, NAME@.service)
    nice: int = 0  # the units' Nice=, applied to the children of simulated runs too (edge/priority.py)
    long_running: bool = True  # False: a oneshot started by a timer (sync), not a process on the bus
    stop_stage: int = STOP_SERVICES

    @property
    def per_sensor(self) -> bool:
        """One process per sensor of the section (a driver), else one process."""
        return NAME_FIELD in self.pattern

    def process(self, instance: str | None = None) -> Process:
        """The process of this kind for the sensor ``instance`` (drivers) or the one process (others)."""
        if self.per_sensor != (instance is not None):
            raise ValueError(f"{self.kind}: instance {instance!r} for pattern {self.pattern!r}")
        return Process(self, instance)

    def processes(self, cfg: Config) -> list[Process]:
        """The processes of this kind the config runs, in the order of its section."""
        if not self.enabled(cfg):
            return []
        if self.per_sensor:
            return [Process(self, name) for name in getattr(cfg, self.section)]
        return [Process(self, None)]


@dataclass(frozen=True)
class Process:
    """One process: a kind and, for a driver, the name of its sensor."""

    kind: ProcessKind
    instance: str | None = None

    @property
    def name(self) -> str:
        """The name it holds on the bus (liveliness, health, logs, its endpoint in [bus.endpoints])."""
        return self.kind.pattern.replace(NAME_FIELD, self.instance or "")

    @property
    def argv(self) -> list[str]:
        """The arguments of ``pothole`` that run it (without --config)."""
        if self.kind.role == "driver":
            return ["driver", self.kind.kind, "--name", self.instance or ""]
        if self.kind.role == "service":
            return ["service", self.kind.kind]
        return [self.kind.kind]

    @property
    def unit(self) -> str:
        """Its systemd unit: the template's instance for a driver (pothole-driver-gps@main.service)."""
        if self.instance is None:
            return self.kind.unit
        return self.kind.unit.replace("@.", f"@{self.instance}.", 1)


def _driver(kind: str, section: str) -> ProcessKind:
    return ProcessKind(
        kind=kind,
        role="driver",
        pattern=f"driver-{kind}-{NAME_FIELD}",
        module=f"drivers.{kind}",
        section=section,
        enabled=_has_sensors(section),
        unit=f"pothole-driver-{kind}@.service",
        stop_stage=STOP_DRIVERS,
    )


def _service(
    kind: str, enabled: Callable[[Config], bool], nice: int = 0, stop_stage: int = STOP_SERVICES
) -> ProcessKind:
    return ProcessKind(
        kind=kind,
        role="service",
        pattern=f"service-{kind}",
        module=f"services.{kind}",
        section=kind,
        enabled=enabled,
        unit=f"pothole-{kind}.service",
        nice=nice,
        stop_stage=stop_stage,
    )


# In start order. The camera services are niced: they work on the newest frame and shed frames when behind,
# while fusion takes every sweep in order and the drivers must drain their sockets (edge/priority.py).
KINDS: tuple[ProcessKind, ...] = (
    _driver("velodyne", "lidar"),
    _driver("camera", "camera"),
    _driver("gps", "gnss"),
    _driver("can", "can"),
    _service("detector", _switched("detector"), nice=5),
    _service("fusion", _switched("fusion")),
    _service("mono", _switched("mono"), nice=5),
    _service("tracker", _always, stop_stage=STOP_TRACKER),
    ProcessKind(
        kind="sync",
        role="tool",
        pattern="service-sync",
        module="tools.sync.cli",
        section="sync",
        enabled=_always,
        unit="pothole-sync.service",
        nice=10,
        long_running=False,
        stop_stage=STOP_TRACKER,
    ),
)

DRIVERS: dict[str, ProcessKind] = {k.kind: k for k in KINDS if k.role == "driver"}
SERVICES: dict[str, ProcessKind] = {k.kind: k for k in KINDS if k.role == "service"}
BY_KIND: dict[str, ProcessKind] = {k.kind: k for k in KINDS}


class UnknownProcessError(KeyError):
    """A process name that no kind of the table produces."""


def processes(cfg: Config) -> list[Process]:
    """Every long-running process this vehicle runs, in start order."""
    return [p for k in KINDS if k.long_running for p in k.processes(cfg)]


def process_names(cfg: Config) -> list[str]:
    """Every long-running process this vehicle runs, by the name it holds on the bus, in start order."""
    return [p.name for p in processes(cfg)]


def process_name(kind: str, instance: str | None = None) -> str:
    """The name of the process of ``kind`` (for a driver: of its sensor ``instance``)."""
    return BY_KIND[kind].process(instance).name


def lookup(name: str) -> Process:
    """The kind and instance of a process name (driver-gps-main -> gps, main); UnknownProcessError if none."""
    for k in KINDS:
        if not k.per_sensor:
            if name == k.pattern:
                return Process(k, None)
            continue
        prefix, _, suffix = k.pattern.partition(NAME_FIELD)
        instance = name[len(prefix) : len(name) - len(suffix)]
        if name.startswith(prefix) and name.endswith(suffix) and instance:
            return Process(k, instance)
    raise UnknownProcessError(name)


def argv_of(name: str) -> list[str]:
    """The ``pothole`` arguments that run the process ``name``: ["driver", "gps", "--name", "main"]."""
    return lookup(name).argv


def unit_of(name: str) -> str:
    """The systemd unit that runs the process ``name``: driver-gps-main -> pothole-driver-gps@main.service."""
    return lookup(name).unit
