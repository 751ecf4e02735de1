"""`pothole install-systemd [--root DIR] [--venv PATH]`: the systemd units, sysusers, tmpfiles and sysctl entries.

The unit files in ``systemd/`` (shipped in the package as ``edge/units``) are literal units for a venv at
/opt/pothole-edge/venv; this command copies them under DIR/etc/systemd/system/ with ExecStart pointing at the real
venv's ``pothole``, and writes what depends on the vehicle config:

- ``<unit>.d/50-config.conf`` drop-ins: the LiDAR's sensor subnet (IPAddressAllow=), non-loopback bus
  endpoints, raw-recording directories (ReadWritePaths=), the detector's model (ConditionPathExists=), a queue
  outside the state directory;
- ``pothole-edge.target.wants/``: exactly the processes the config runs (``edge.config.process_names``), so a
  disabled detector is never started; the sync timer and the network-online trigger;
- DIR/usr/lib/sysusers.d/pothole-edge.conf (one static ``pothole`` user, shared by tracker and sync),
  DIR/usr/lib/tmpfiles.d/pothole-edge.conf, DIR/usr/lib/sysctl.d/60-pothole-edge.conf (LiDAR receive buffer).

Re-running is idempotent: stale drop-ins and links of processes the config no longer runs are removed.
It never starts anything; it prints the commands that do.
"""

from __future__ import annotations

import argparse
import contextlib
import ipaddress
import re
import shutil
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from edge.config import Config, ConfigError, load_config, process_names
from edge.config.schema import Record
from edge.detect.model_path import resolve_model
from edge.processes import DRIVERS, UnknownProcessError, lookup

SHIPPED_VENV = "/opt/pothole-edge/venv"
UNIT_CONFIG = "/etc/pothole-edge/config.toml"
STATE_DIR = "/var/lib/pothole-edge"
CREDENTIALS_DIR = "/etc/pothole-edge/credentials"
SYNC_ENV = "/etc/pothole-edge/sync.env"
DROPIN = "50-config.conf"
TARGET = "pothole-edge.target"
# Paths that ProtectHome=yes hides from every unit.
HOME_PREFIXES = ("/home", "/root", "/run/user")
_INSTANCE_RE = re.compile(r"^[A-Za-z0-9_.:]+(?:-[A-Za-z0-9_.:]+)*$")


class InstallError(Exception):
    """A problem the operator must fix before the units can be written."""


@contextlib.contextmanager
def units_source() -> Iterator[Path]:
    """The shipped unit files: the package data ``edge/units`` (in a checkout, the link to systemd/), as a
    folder for as long as the context lasts."""
    with resources.as_file(resources.files("edge") / "units") as path:
        yield path


def unit_for_process(process: str) -> tuple[str, str]:
    """(unit name, template file) of a process name from ``process_names``: driver-gps-main -> gps@main."""
    try:
        proc = lookup(process)
    except UnknownProcessError:
        raise InstallError(f"no systemd unit for process {process!r}") from None
    if proc.instance is not None and not _INSTANCE_RE.match(proc.instance):
        raise InstallError(
            f"sensor name {proc.instance!r} (process {process}) cannot be a systemd instance name: "
            "use letters, digits, '_', '.', ':' and single '-'"
        )
    return proc.unit, proc.kind.unit


def _is_under(path: str, prefix: str) -> bool:
    p, q = Path(path), Path(prefix)
    return p == q or q in p.parents


def _in_home(path: str) -> bool:
    return any(_is_under(path, h) for h in HOME_PREFIXES)


@dataclass
class Plan:
    """Everything to write, computed from the config before touching the tree."""

    enabled: dict[str, str] = field(default_factory=dict)  # unit -> template file
    dropins: dict[str, list[str]] = field(default_factory=dict)  # unit -> [Section] lines
    tmpfiles: list[str] = field(default_factory=list)
    rmem_max: int = 0
    warnings: list[str] = field(default_factory=list)

    def add(self, unit: str, section: str, line: str) -> None:
        lines = self.dropins.setdefault(unit, [])
        header = f"[{section}]"
        if header not in lines:
            lines.append(header)
        # keep lines grouped under their section header
        idx = lines.index(header) + 1
        while idx < len(lines) and not lines[idx].startswith("["):
            idx += 1
        if line not in lines:
            lines.insert(idx, line)


def _endpoint_ip(endpoint: str) -> str | None:
    """The host of a Zenoh endpoint (tcp/10.0.0.2:7447) when it is an IP address; None otherwise."""
    _, _, rest = endpoint.partition("/")
    host = rest.rsplit(":", 1)[0].strip("[]")
    try:
        return str(ipaddress.ip_address(host))
    except ValueError:
        return None


def plan_for(cfg: Config, venv: str, package_dir: Path | None) -> Plan:
    plan = Plan()
    for proc in process_names(cfg):
        unit, template = unit_for_process(proc)
        plan.enabled[unit] = template
    long_running = list(plan.enabled)

    # the bus: other computers on the vehicle network
    extra_ips: list[str] = []
    for proc, ep in cfg.bus.endpoints.items():
        ip = _endpoint_ip(ep)
        if ip is None:
            plan.warnings.append(f"bus.endpoints.{proc}: {ep!r} is not an IP address; IPAddressAllow= cannot name it")
        elif not ipaddress.ip_address(ip).is_loopback and ip not in extra_ips:
            extra_ips.append(ip)
    for unit in long_running:
        for ip in extra_ips:
            plan.add(unit, "Service", f"IPAddressAllow={ip}")

    for name, lidar in cfg.lidar.items():
        unit = DRIVERS["velodyne"].process(name).unit
        net = ipaddress.ip_network(lidar.sensor_subnet, strict=False)
        plan.add(unit, "Service", f"IPAddressAllow={net}")
        plan.rmem_max = max(plan.rmem_max, lidar.rcvbuf_bytes)

    records: list[tuple[str, Record | None]] = [
        (kind.process(n).unit, s.record) for kind in DRIVERS.values() for n, s in getattr(cfg, kind.section).items()
    ]
    for unit, rec in records:
        if rec is None:
            continue
        if not Path(rec.dir).is_absolute():
            raise InstallError(f"{unit}: record.dir {rec.dir!r} must be an absolute path under systemd")
        plan.add(unit, "Service", f"ReadWritePaths={rec.dir}")
        line = f"d {rec.dir} 0750 pothole pothole -"
        if line not in plan.tmpfiles:
            plan.tmpfiles.append(line)
        if _is_under(rec.dir, "/tmp") or _is_under(rec.dir, "/var/tmp"):
            plan.warnings.append(f"{unit}: record.dir {rec.dir} is under PrivateTmp= and vanishes with the unit")

    if cfg.detector.enabled:
        model = str(resolve_model(cfg.detector.model))  # builtin:NAME is a file in the installed package
        if not Path(model).is_absolute():
            raise InstallError(f"detector.model {model!r} must be an absolute path under systemd")
        plan.add("pothole-detector.service", "Unit", f"ConditionPathExists={model}")
        if _in_home(model):
            plan.warnings.append(f"detector.model {model} is under a home directory, which ProtectHome= hides")

    queue_dir = str(Path(cfg.queue.path).parent)
    if not Path(queue_dir).is_absolute():
        raise InstallError(f"queue.path {cfg.queue.path!r} must be an absolute path under systemd")
    if not _is_under(queue_dir, STATE_DIR):
        plan.warnings.append(
            f"queue.path {cfg.queue.path} is outside {STATE_DIR} (the units' StateDirectory); "
            f'set queue.path = "{STATE_DIR}/queue.sqlite" on a vehicle'
        )
        for unit in ("pothole-tracker.service", "pothole-sync.service"):
            plan.add(unit, "Service", f"ReadWritePaths=-{queue_dir}")
        if _is_under(queue_dir, "/tmp"):
            plan.warnings.append("a queue under /tmp is private to each unit (PrivateTmp=): sync would not see it")

    needs_home = [p for p in (venv, str(package_dir) if package_dir else "") if p and _in_home(p)]
    if needs_home:
        plan.warnings.append(
            f"{', '.join(needs_home)} is under a home directory: ProtectHome=read-only instead of yes "
            f"(install the venv under /opt/pothole-edge for the full hardening)"
        )
        for unit in [*long_running, "pothole-sync.service"]:
            plan.add(unit, "Service", "ProtectHome=read-only")
    return plan


def _write(path: Path, text: str, written: list[Path]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")
    path.chmod(0o644)
    written.append(path)


def _link(wants: Path, unit: str, template: str, written: list[Path]) -> None:
    wants.mkdir(parents=True, exist_ok=True)
    link = wants / unit
    target = f"../{template}"
    if link.is_symlink() or link.exists():
        if link.is_symlink() and str(link.readlink()) == target:
            written.append(link)
            return
        link.unlink()
    link.symlink_to(target)
    written.append(link)


def install(
    cfg: Config,
    config_source: str,
    root: Path,
    venv: str,
    units_dir: Path,
    package_dir: Path | None = None,
) -> tuple[list[Path], list[str]]:
    """Write the tree under ``root``; (files and links written, warnings)."""
    if not venv.startswith("/"):
        raise InstallError(f"--venv {venv!r} must be an absolute path")
    if any(c.isspace() for c in venv) or "%" in venv or "$" in venv:
        raise InstallError(f"--venv {venv!r}: ExecStart= cannot take whitespace, '%' or '$' in the path")
    if not units_dir.is_dir():
        raise InstallError(f"unit files not found: {units_dir} (pass --units DIR, the project's systemd/ folder)")
    templates = sorted(p for p in units_dir.iterdir() if p.suffix in (".service", ".target", ".timer"))
    if not templates:
        raise InstallError(f"no unit files in {units_dir}")
    plan = plan_for(cfg, venv, package_dir)
    warnings = list(plan.warnings)
    binary = f"{venv}/bin/pothole"
    if not (root / binary.lstrip("/")).exists() and not Path(binary).exists():
        warnings.append(f"{binary} does not exist (yet): every unit's ExecStart= runs it")

    unit_dir = root / "etc/systemd/system"
    written: list[Path] = []
    for tpl in templates:
        text = tpl.read_text(encoding="utf-8").replace(SHIPPED_VENV, venv)
        _write(unit_dir / tpl.name, text, written)

    # drop-ins: written where the config needs them, removed where it no longer does
    known = set(plan.dropins)
    for old in unit_dir.glob(f"pothole-*.d/{DROPIN}"):
        if old.parent.name[: -len(".d")] not in known:
            old.unlink()
            if not any(old.parent.iterdir()):
                old.parent.rmdir()
    for unit, lines in sorted(plan.dropins.items()):
        body = "\n".join(("\n" + ln) if ln.startswith("[") and i else ln for i, ln in enumerate(lines))
        text = (
            f"# Written by `pothole install-systemd` from {Path(config_source).absolute()};"
            " re-run it after changing the config.\n"
        )
        _write(unit_dir / f"{unit}.d" / DROPIN, text + body + "\n", written)

    # enablement: exactly what the config runs
    wants = unit_dir / f"{TARGET}.wants"
    if wants.is_dir():
        for link in wants.iterdir():
            if link.name.startswith("pothole-") and link.name not in plan.enabled:
                link.unlink()
    for unit, template in sorted(plan.enabled.items()):
        _link(wants, unit, template, written)
    _link(unit_dir / "multi-user.target.wants", TARGET, TARGET, written)
    _link(unit_dir / "timers.target.wants", "pothole-sync.timer", "pothole-sync.timer", written)
    _link(unit_dir / "network-online.target.wants", "pothole-sync.service", "pothole-sync.service", written)

    lib = root / "usr/lib"
    _write(
        lib / "sysusers.d/pothole-edge.conf",
        "# Pothole Edge: one static system user; the tracker writes the queue, sync its delivery state.\n"
        f'u pothole - "Pothole Edge" {STATE_DIR}\n',
        written,
    )
    tmpfiles = [
        "# Pothole Edge: config, credentials (root only), the queue's state directory, raw recordings.",
        "d /etc/pothole-edge 0755 root root -",
        f"d {CREDENTIALS_DIR} 0700 root root -",
        f"d {STATE_DIR} 0700 pothole pothole -",
        *plan.tmpfiles,
    ]
    _write(lib / "tmpfiles.d/pothole-edge.conf", "\n".join(tmpfiles) + "\n", written)
    sysctl = lib / "sysctl.d/60-pothole-edge.conf"
    if plan.rmem_max:
        _write(
            sysctl,
            "# Pothole Edge: let the Velodyne driver get the UDP receive buffer it asks for (lidar.*.rcvbuf_bytes).\n"
            f"net.core.rmem_max = {plan.rmem_max}\n",
            written,
        )
    elif sysctl.exists():
        sysctl.unlink()
    return written, warnings


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default="/", help="filesystem root to write under (default: /)")
    parser.add_argument(
        "--venv",
        default=sys.prefix,
        help=f"the venv whose bin/pothole the units run (default: this interpreter's, {sys.prefix})",
    )
    parser.add_argument("--units", default=None, help="folder of the unit templates (default: the shipped ones)")


def run(args: argparse.Namespace) -> int:
    root = Path(args.root)
    config_path = args.config or str(root / UNIT_CONFIG.lstrip("/"))
    try:
        cfg = load_config(config_path)
    except ConfigError as exc:
        print(f"pothole install-systemd: {exc}", file=sys.stderr)
        if args.config is None:
            print(f"pothole install-systemd: pass --config FILE or install {UNIT_CONFIG} first", file=sys.stderr)
        return 2
    venv = str(Path(args.venv).absolute())
    package_dir = None
    if Path(venv) == Path(sys.prefix).absolute():
        import edge

        package_dir = Path(edge.__file__).resolve().parent
    try:
        with contextlib.nullcontext(Path(args.units)) if args.units else units_source() as units_dir:
            written, warnings = install(cfg, config_path, root, venv, units_dir, package_dir)
    except (InstallError, OSError) as exc:
        print(f"pothole install-systemd: {exc}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"pothole install-systemd: warning: {w}", file=sys.stderr)
    installed_config = root / UNIT_CONFIG.lstrip("/")
    if not installed_config.exists():
        installed_config.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(config_path, installed_config)
        installed_config.chmod(0o644)
        written.append(installed_config)
    elif installed_config.read_bytes() != Path(config_path).read_bytes():
        print(
            f"pothole install-systemd: warning: the units read {UNIT_CONFIG}, which differs from {config_path}",
            file=sys.stderr,
        )
    for path in written:
        print(path)
    if str(root) == "/":
        print(
            "next: systemd-sysusers && systemd-tmpfiles --create && sysctl --system && systemctl daemon-reload "
            "&& systemctl start pothole-edge.target pothole-sync.timer",
            file=sys.stderr,
        )
    return 0
