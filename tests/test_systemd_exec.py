"""Each installed unit's ExecStart run as systemd would: its Environment=, a real $NOTIFY_SOCKET, $WATCHDOG_USEC,
and the unit's own seccomp policy (SystemCallFilter=, SystemCallErrorNumber=, RestrictAddressFamilies=,
SystemCallArchitectures=native) plus NoNewPrivileges= and MemoryDenyWriteExecute= applied with libseccomp and
prctl before exec. The process must send READY=1 and keep pinging WATCHDOG=1; a hung worker must stop pinging.

What is not emulated here (it needs systemd as PID 1): User=, the mount namespace (ProtectSystem= ...), the
cgroup IP filter and DeviceAllow=. `systemd-analyze verify/security` check those units statically.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import importlib.util
import itertools
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from harness import make_config
from test_systemd_install import install_tree

# The watchdog the test hands the process: shorter than the units' WatchdogSec= so pings come quickly.
TEST_WATCHDOG_S = 2.0
READY_TIMEOUT_S = 30.0
PEER = Path(__file__).parent / "procs" / "peer.py"


# ---- unit files --------------------------------------------------------------------------------------------


@dataclass
class Unit:
    """A parsed unit file: every key's values in order (systemd keys accumulate)."""

    sections: dict[str, dict[str, list[str]]] = field(default_factory=dict)

    def get(self, section: str, key: str) -> list[str]:
        return self.sections.get(section, {}).get(key, [])

    def one(self, section: str, key: str) -> str:
        values = self.get(section, key)
        assert values, f"[{section}] {key}= missing"
        return values[-1]


def parse_unit(*paths: Path) -> Unit:
    """The unit and its drop-ins, in order (an empty assignment resets a list, as in systemd)."""
    unit = Unit()
    for path in paths:
        section = ""
        pending = ""
        for raw in path.read_text().splitlines():
            line = pending + raw.strip()
            pending = ""
            if line.endswith("\\"):
                pending = line[:-1] + " "
                continue
            if not line or line[0] in "#;":
                continue
            if line.startswith("["):
                section = line.strip("[]")
                unit.sections.setdefault(section, {})
                continue
            key, _, value = line.partition("=")
            values = unit.sections.setdefault(section, {}).setdefault(key.strip(), [])
            if value.strip() == "":
                values.clear()
            else:
                values.append(value.strip())
    return unit


def seconds(value: str) -> float:
    units = {"ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}
    for suffix, scale in sorted(units.items(), key=lambda kv: -len(kv[0])):
        if value.endswith(suffix):
            return float(value[: -len(suffix)]) * scale
    return float(value)


def specifiers(text: str, instance: str, creds: str) -> str:
    out, i = [], 0
    while i < len(text):
        if text[i] == "%" and i + 1 < len(text):
            c = text[i + 1]
            out.append({"i": instance, "I": instance, "d": creds, "%": "%"}[c])
            i += 2
        else:
            out.append(text[i])
            i += 1
    return "".join(out)


# ---- the sandbox: libseccomp through ctypes -----------------------------------------------------------------

SCMP_ACT_ALLOW = 0x7FFF0000
SCMP_CMP_EQ = 4
PR_SET_NO_NEW_PRIVS = 38
PR_SET_MDWE = 65
PR_MDWE_REFUSE_EXEC_GAIN = 1
AF_NUMBERS = {n: int(getattr(socket, n)) for n in dir(socket) if n.startswith("AF_") and n != "AF_UNSPEC"}
AF_MAX = 46


def scmp_act_errno(err: int) -> int:
    return 0x00050000 | (err & 0xFFFF)


class ScmpArgCmp(ctypes.Structure):
    _fields_ = [("arg", ctypes.c_uint), ("op", ctypes.c_int), ("a", ctypes.c_uint64), ("b", ctypes.c_uint64)]


def syscall_groups(exe: str) -> dict[str, list[str]]:
    """`systemd-analyze syscall-filter`: every @group and its members (syscalls and nested groups)."""
    out = subprocess.run([exe, "syscall-filter", "--no-pager"], capture_output=True, text=True, timeout=30).stdout
    groups: dict[str, list[str]] = {}
    current = None
    for line in out.splitlines():
        if line.startswith("@"):
            current = line.strip()
            groups[current] = []
        elif current and line.startswith(" ") and not line.strip().startswith("#") and line.strip():
            groups[current].append(line.strip())
    return groups


def expand(names: list[str], groups: dict[str, list[str]]) -> set[str]:
    out: set[str] = set()
    for n in names:
        if n.startswith("@"):
            out |= expand(groups[n], groups)
        else:
            out.add(n)
    return out


@dataclass
class Sandbox:
    """The unit's syscall policy as systemd builds it, ready to load in the child before exec."""

    allowed: set[str]
    error: int
    families: set[int] | None
    mdwe: bool
    nnp: bool


def sandbox_of(unit: Unit, exe: str) -> Sandbox:
    groups = syscall_groups(exe)
    allowed: set[str] = set()
    for entry in unit.get("Service", "SystemCallFilter"):
        deny = entry.startswith("~")
        names = expand(entry.lstrip("~").split(), groups)
        if not allowed and not deny:
            allowed |= expand(["@default"], groups)  # systemd always adds @default to an allow list
        allowed = allowed - names if deny else allowed | names
    assert allowed, "the unit has no SystemCallFilter= allow list"
    err = getattr(errno, unit.one("Service", "SystemCallErrorNumber"))
    fams = unit.get("Service", "RestrictAddressFamilies")
    families = {AF_NUMBERS[f] for f in " ".join(fams).split()} if fams else None
    return Sandbox(
        allowed=allowed,
        error=err,
        families=families,
        mdwe=unit.get("Service", "MemoryDenyWriteExecute")[-1:] == ["yes"],
        nnp=unit.get("Service", "NoNewPrivileges")[-1:] == ["yes"],
    )


def preexec(sb: Sandbox) -> Callable[[], None]:
    """A preexec_fn loading the policy (resolved in the parent; the child only calls into libseccomp)."""
    libname = ctypes.util.find_library("seccomp")
    if libname is None:
        pytest.skip("libseccomp not installed (run .ci/install-systemd-tools.sh)")
    lib = ctypes.CDLL(libname, use_errno=True)
    libc = ctypes.CDLL(None, use_errno=True)
    lib.seccomp_init.restype = ctypes.c_void_p
    lib.seccomp_init.argtypes = [ctypes.c_uint32]
    lib.seccomp_rule_add_array.argtypes = [
        ctypes.c_void_p,
        ctypes.c_uint32,
        ctypes.c_int,
        ctypes.c_uint,
        ctypes.POINTER(ScmpArgCmp),
    ]
    lib.seccomp_load.argtypes = [ctypes.c_void_p]
    lib.seccomp_syscall_resolve_name.argtypes = [ctypes.c_char_p]
    nrs = sorted({n for n in (lib.seccomp_syscall_resolve_name(s.encode()) for s in sb.allowed) if n >= 0})
    socket_nr = lib.seccomp_syscall_resolve_name(b"socket")
    if sb.families is not None and socket_nr in nrs:
        nrs.remove(socket_nr)
    eq = [ScmpArgCmp(0, SCMP_CMP_EQ, f, 0) for f in range(AF_MAX)]

    def apply() -> None:
        if sb.nnp and libc.prctl(PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) != 0:
            os._exit(120)
        mdwe_failed = sb.mdwe and libc.prctl(PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN, 0, 0, 0) != 0
        if mdwe_failed and ctypes.get_errno() != errno.EINVAL:  # EINVAL: a kernel before 6.3 has no MDWE prctl
            os._exit(121)
        ctx = lib.seccomp_init(scmp_act_errno(sb.error))
        if not ctx:
            os._exit(122)
        for nr in nrs:
            if lib.seccomp_rule_add_array(ctx, SCMP_ACT_ALLOW, nr, 0, None) != 0:
                os._exit(123)
        if sb.families is not None:
            for f in range(AF_MAX):
                action = SCMP_ACT_ALLOW if f in sb.families else scmp_act_errno(errno.EAFNOSUPPORT)
                if lib.seccomp_rule_add_array(ctx, action, socket_nr, 1, ctypes.byref(eq[f])) != 0:
                    os._exit(124)
        if lib.seccomp_load(ctx) != 0:
            os._exit(125)

    return apply


# ---- the notify socket ---------------------------------------------------------------------------------------


class NotifySocket:
    """A bound unix datagram socket standing in for systemd's $NOTIFY_SOCKET."""

    def __init__(self) -> None:
        self.dir = tempfile.mkdtemp(prefix="sdn", dir="/tmp")  # short: sun_path is 108 bytes
        self.path = os.path.join(self.dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.events: list[tuple[float, str]] = []

    def pump(self, until: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.sock.settimeout(min(left, 0.2))
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            now = time.monotonic()
            for item in data.decode().split("\n"):
                self.events.append((now, item))
        return True

    def times(self, item: str) -> list[float]:
        return [t for t, e in self.events if e == item]

    def close(self) -> None:
        self.sock.close()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def notify() -> Iterator[NotifySocket]:
    s = NotifySocket()
    yield s
    s.close()


def systemd_env(unit: Unit, instance: str, notify: NotifySocket, state_dir: Path, creds: str) -> dict[str, str]:
    """The environment systemd gives the unit's main process (no inheritance from the test)."""
    env = {
        "PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin",
        "LANG": "C.UTF-8",
        "USER": unit.one("Service", "User"),
        "LOGNAME": unit.one("Service", "User"),
        "HOME": "/var/lib/pothole-edge",
        "SHELL": "/usr/sbin/nologin",
        "INVOCATION_ID": os.urandom(16).hex(),
        "NOTIFY_SOCKET": notify.path,
        "WATCHDOG_USEC": str(int(TEST_WATCHDOG_S * 1e6)),
    }
    if unit.get("Service", "StateDirectory"):
        env["STATE_DIRECTORY"] = str(state_dir)
    for assignment in unit.get("Service", "Environment"):
        for word in shlex.split(specifiers(assignment, instance, creds)):
            k, _, v = word.partition("=")
            env[k] = v
    return env


# ---- the units under test -------------------------------------------------------------------------------------

INSTANCES = {  # the simulated vehicle's sensors, one per driver template
    "pothole-driver-camera@.service": "front",
    "pothole-driver-velodyne@.service": "roof",
    "pothole-driver-gps@.service": "main",
    "pothole-driver-can@.service": "vehicle",
}
UNITS = [
    *INSTANCES,
    "pothole-detector.service",
    "pothole-fusion.service",
    "pothole-mono.service",
    "pothole-tracker.service",
]


def systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze not installed (run .ci/install-systemd-tools.sh)")
    return exe


def installed(tmp_path: Path, cfgpath: Path, template: str) -> tuple[Unit, str]:
    root, res = install_tree(tmp_path, cfgpath)
    assert res.returncode == 0, res.stderr
    instance = INSTANCES.get(template, "")
    sysdir = root / "etc/systemd/system"
    name = template.replace("@.", f"@{instance}.") if instance else template
    paths = [sysdir / template, *sorted((sysdir / f"{name}.d").glob("*.conf"))]
    return parse_unit(*paths), instance


def command_module(argv: list[str]) -> str:
    """The module `pothole ...` imports for this command line (drivers.gps, services.tracker ...)."""
    sub = argv[1]
    if sub == "driver":
        return f"drivers.{argv[2]}"
    if sub == "service":
        return f"services.{argv[2]}"
    raise AssertionError(f"unexpected ExecStart {argv}")


@dataclass
class Started:
    popen: subprocess.Popen[bytes]
    log: Path

    def stop(self) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(10)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(5)
            return -9


def start_as_systemd(
    unit: Unit, argv: list[str], instance: str, notify: NotifySocket, tmp_path: Path, label: str
) -> Started:
    exe = systemd_analyze()
    sb = sandbox_of(unit, exe)
    state = tmp_path / "state"
    state.mkdir(exist_ok=True)
    env = systemd_env(unit, instance, notify, state, str(tmp_path / "credentials"))
    log = tmp_path / f"{label}.log"
    with open(log, "wb") as err:
        popen = subprocess.Popen(
            argv,
            env=env,
            cwd="/",
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=err,
            preexec_fn=preexec(sb),  # the sandbox loads between fork and exec
        )
    return Started(popen, log)


@pytest.mark.parametrize("template", UNITS)
def test_execstart_sends_ready_and_watchdog_pings(tmp_path: Path, notify: NotifySocket, template: str) -> None:
    def patch(raw: dict[str, Any]) -> None:
        raw["gnss"]["main"]["port"] = str(tmp_path / "no-such-gps")  # a missing device still gives READY=1
        if template == "pothole-detector.service":
            raw["detector"] = {"enabled": True, "model": "builtin:pothole-det"}  # the shipped model

    cfgpath = make_config(tmp_path, patch)
    unit, instance = installed(tmp_path, cfgpath, template)
    argv = shlex.split(specifiers(unit.one("Service", "ExecStart"), instance, ""))
    assert argv[0] == f"{sys.prefix}/bin/pothole"
    assert unit.one("Service", "Type") == "notify"
    assert seconds(unit.one("Service", "WatchdogSec")) >= TEST_WATCHDOG_S
    module = command_module(argv)
    if importlib.util.find_spec(module.split(".")[0]) is None or importlib.util.find_spec(module) is None:
        pytest.skip(f"{template}: `{' '.join(argv[1:3])}` needs {module}, which does not exist yet")
    i = argv.index("--config")
    argv[i + 1] = str(cfgpath)  # the vehicle's /etc/pothole-edge/config.toml -> this test's vehicle
    proc = start_as_systemd(unit, argv, instance, notify, tmp_path, template)
    try:
        ready = notify.pump(lambda: bool(notify.times("READY=1")) or proc.popen.poll() is not None, READY_TIMEOUT_S)
        assert ready and notify.times("READY=1"), f"no READY=1 from {template}:\n{proc.log.read_text()[-3000:]}"
        notify.pump(lambda: len(notify.times("WATCHDOG=1")) >= 3, 4 * TEST_WATCHDOG_S)
        assert len(notify.times("WATCHDOG=1")) >= 3, proc.log.read_text()[-3000:]
    finally:
        rc = proc.stop()
    assert rc == 0, proc.log.read_text()[-3000:]
    notify.pump(lambda: bool(notify.times("STOPPING=1")), 1.0)
    assert notify.times("STOPPING=1")


def peer_under(tmp_path: Path, notify: NotifySocket, *peer_args: str) -> Started:
    """tests/procs/peer.py (a real edge.runtime process) under the tracker unit's environment and sandbox."""
    cfgpath = make_config(tmp_path)
    unit, _ = installed(tmp_path, cfgpath, "pothole-tracker.service")
    argv = [sys.executable, str(PEER), str(cfgpath), "service-tracker", *peer_args]
    return start_as_systemd(unit, argv, "", notify, tmp_path, "peer")


def test_runtime_under_the_unit_sandbox_is_ready_and_pings(tmp_path: Path, notify: NotifySocket) -> None:
    proc = peer_under(tmp_path, notify, "pub")
    try:
        assert notify.pump(lambda: len(notify.times("WATCHDOG=1")) >= 4, READY_TIMEOUT_S), proc.log.read_text()
        assert notify.times("READY=1")
        pings = notify.times("WATCHDOG=1")
        gaps = [b - a for a, b in itertools.pairwise(pings)]
        assert max(gaps) < TEST_WATCHDOG_S  # systemd would never fire
    finally:
        rc = proc.stop()
    assert rc == 0, proc.log.read_text()


def test_sandbox_is_real(tmp_path: Path, notify: NotifySocket) -> None:
    """The same sandbox refuses what the unit forbids: a netlink socket in the tracker (EAFNOSUPPORT) and
    a @privileged syscall (EPERM), so the passing tests above mean something."""
    exe = systemd_analyze()
    cfgpath = make_config(tmp_path)
    unit, _ = installed(tmp_path, cfgpath, "pothole-tracker.service")
    code = (
        "import errno, os, socket\n"
        "try:\n socket.socket(socket.AF_NETLINK, socket.SOCK_RAW)\n print('netlink ok')\n"
        "except OSError as e:\n print('netlink', errno.errorcode[e.errno])\n"
        "try:\n os.chroot('/')\n print('chroot ok')\n"
        "except OSError as e:\n print('chroot', errno.errorcode[e.errno])\n"
        "socket.socket(socket.AF_INET, socket.SOCK_STREAM).close(); print('inet ok')\n"
    )
    sb = sandbox_of(unit, exe)
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=30, preexec_fn=preexec(sb)
    )
    assert out.stdout.split("\n")[:3] == ["netlink EAFNOSUPPORT", "chroot EPERM", "inet ok"], out


def test_hung_worker_stops_pinging(tmp_path: Path, notify: NotifySocket) -> None:
    hang_after = 1.5
    proc = peer_under(tmp_path, notify, "pub", "--hang-after", str(hang_after))
    try:
        assert notify.pump(lambda: bool(notify.times("READY=1")), READY_TIMEOUT_S), proc.log.read_text()
        ready = notify.times("READY=1")[0]
        # long enough for systemd's watchdog to fire twice over
        notify.pump(lambda: False, hang_after + 2.5 * TEST_WATCHDOG_S)
        pings = notify.times("WATCHDOG=1")
        assert pings and pings[0] - ready < hang_after, "no pings before the hang"
        last = max(pings)
        silent = time.monotonic() - last
        assert silent > TEST_WATCHDOG_S, f"still pinging {silent:.1f} s ago: systemd would not kill it"
        assert proc.popen.poll() is None  # alive but silent: exactly what WatchdogSec= is for
    finally:
        proc.stop()
