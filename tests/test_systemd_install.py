"""`pothole install-systemd`: the tree it writes, `systemd-analyze verify` and `security` on that tree."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from harness import make_config, pothole_cmd

from edge.config import load_config, process_names

HOST_UNITS = Path("/usr/lib/systemd/system")
MAX_EXPOSURE = 2.5
LONG_RUNNING_TEMPLATES = [
    "pothole-driver-camera@.service",
    "pothole-driver-velodyne@.service",
    "pothole-driver-gps@.service",
    "pothole-driver-can@.service",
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


def install_tree(tmp_path: Path, cfg: Path, *extra: str) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """Run the real CLI: `pothole install-systemd --root ROOT --venv <this venv> --config CFG`."""
    root = tmp_path / "root"
    res = subprocess.run(
        pothole_cmd("install-systemd", "--root", str(root), "--venv", sys.prefix, "--config", str(cfg), *extra),
        capture_output=True,
        text=True,
        timeout=60,
    )
    return root, res


def make_verifiable(root: Path) -> None:
    """What `verify --root` needs besides our units: the host's own units (sysinit.target ...) and the
    ExecStart binary at its path inside the root (a copy of the real venv's script)."""
    lib = root / "usr/lib/systemd/system"
    if not lib.exists():
        shutil.copytree(HOST_UNITS, lib, symlinks=True)
    binary = root / sys.prefix.lstrip("/") / "bin/pothole"
    binary.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(Path(sys.prefix) / "bin/pothole", binary)


def unit_names(cfgpath: Path) -> list[str]:
    """Every unit the config enables, plus sync and its timer, as `verify` takes them."""
    cfg = load_config(cfgpath)
    names = []
    for proc in process_names(cfg):
        kind, _, rest = proc.partition("-")
        if kind == "driver":
            drv, _, inst = rest.partition("-")
            names.append(f"pothole-driver-{drv}@{inst}.service")
        else:
            names.append(f"pothole-{rest}.service")
    return [*names, "pothole-sync.service", "pothole-sync.timer", "pothole-edge.target"]


def with_detector(tmp_path: Path) -> Any:
    model = tmp_path / "model.onnx"
    model.write_bytes(b"not really a model")

    def patch(raw: dict[str, Any]) -> None:
        raw["detector"] = {"enabled": True, "model": str(model), "camera": "front"}
        raw["lidar"]["roof"]["sensor_subnet"] = "192.168.1.0/24"

    return patch


@pytest.fixture
def full_config(tmp_path: Path) -> Path:
    """The simulated vehicle with the detector on and a LiDAR on its own subnet: every unit in use."""
    return make_config(tmp_path, with_detector(tmp_path))


def test_writes_units_dropins_and_enables_what_the_config_runs(tmp_path: Path, full_config: Path) -> None:
    root, res = install_tree(tmp_path, full_config)
    assert res.returncode == 0, res.stderr
    sysdir = root / "etc/systemd/system"
    for tpl in [*LONG_RUNNING_TEMPLATES, "pothole-sync.service", "pothole-sync.timer", "pothole-edge.target"]:
        assert (sysdir / tpl).is_file(), tpl
    gps = (sysdir / "pothole-driver-gps@.service").read_text()
    assert f"ExecStart={sys.prefix}/bin/pothole driver gps --name %i --config /etc/pothole-edge/config.toml" in gps
    assert "/opt/pothole-edge/venv" not in gps
    # the LiDAR unit receives from the sensor's subnet, from the config
    dropin = (sysdir / "pothole-driver-velodyne@roof.service.d/50-config.conf").read_text()
    assert "IPAddressAllow=192.168.1.0/24" in dropin
    # the detector only runs when its model is there
    det = (sysdir / "pothole-detector.service.d/50-config.conf").read_text()
    assert f"ConditionPathExists={tmp_path / 'model.onnx'}" in det
    wants = sorted(p.name for p in (sysdir / "pothole-edge.target.wants").iterdir())
    expected = sorted(n for n in unit_names(full_config) if n.endswith(".service") and "sync" not in n)
    assert wants == expected
    link = sysdir / "pothole-edge.target.wants/pothole-driver-gps@main.service"
    assert link.resolve() == (sysdir / "pothole-driver-gps@.service").resolve()
    assert (sysdir / "timers.target.wants/pothole-sync.timer").resolve() == (sysdir / "pothole-sync.timer").resolve()
    assert (sysdir / "multi-user.target.wants/pothole-edge.target").exists()
    sysusers = (root / "usr/lib/sysusers.d/pothole-edge.conf").read_text()
    assert re.search(r"^u pothole - ", sysusers, re.M)
    tmpfiles = (root / "usr/lib/tmpfiles.d/pothole-edge.conf").read_text()
    assert "d /var/lib/pothole-edge 0700 pothole pothole -" in tmpfiles
    assert "d /etc/pothole-edge/credentials 0700 root root -" in tmpfiles
    sysctl = (root / "usr/lib/sysctl.d/60-pothole-edge.conf").read_text()
    assert f"net.core.rmem_max = {8 * 1024 * 1024}" in sysctl
    assert (root / "etc/pothole-edge/config.toml").read_bytes() == full_config.read_bytes()


def test_rerun_removes_what_the_config_no_longer_runs(tmp_path: Path, full_config: Path) -> None:
    root, res = install_tree(tmp_path, full_config)
    assert res.returncode == 0, res.stderr
    sysdir = root / "etc/systemd/system"
    assert (sysdir / "pothole-edge.target.wants/pothole-detector.service").is_symlink()

    def patch(raw: dict[str, Any]) -> None:
        raw["detector"] = {"enabled": False}
        raw["fusion"] = {"enabled": False}
        del raw["lidar"]

    smaller = make_config(tmp_path, patch, "small.toml")
    root2, res2 = install_tree(tmp_path, smaller)
    assert root2 == root and res2.returncode == 0, res2.stderr
    wants = {p.name for p in (sysdir / "pothole-edge.target.wants").iterdir()}
    assert "pothole-detector.service" not in wants
    assert "pothole-driver-velodyne@roof.service" not in wants
    assert "pothole-fusion.service" not in wants
    assert "pothole-tracker.service" in wants
    assert not (sysdir / "pothole-detector.service.d").exists()
    assert not (sysdir / "pothole-driver-velodyne@roof.service.d").exists()
    assert not (root / "usr/lib/sysctl.d/60-pothole-edge.conf").exists()
    assert "differs from" in res2.stderr  # the installed config is the first one; the operator is told


def test_bad_input_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("schema = 1\n[vehicle]\nid = 'x'\n")
    root, res = install_tree(tmp_path, bad)
    assert res.returncode == 2
    assert "invalid config" in res.stderr and "bus" in res.stderr
    assert not (root / "etc/systemd/system").exists()
    cfg = make_config(tmp_path)
    res = subprocess.run(
        pothole_cmd("install-systemd", "--root", str(tmp_path / "r2"), "--venv", "relative/venv", "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0  # a relative venv is made absolute
    assert "does not exist" in res.stderr  # ... and it has no bin/pothole: warned
    res = subprocess.run(
        pothole_cmd("install-systemd", "--root", str(tmp_path / "r3"), "--venv", "/opt/my venv", "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "whitespace" in res.stderr


def test_systemd_analyze_verify_is_silent(tmp_path: Path, full_config: Path) -> None:
    exe = systemd_analyze()
    root, res = install_tree(tmp_path, full_config)
    assert res.returncode == 0, res.stderr
    make_verifiable(root)
    names = unit_names(full_config)
    assert len(names) == 11
    out = subprocess.run([exe, "verify", f"--root={root}", *names], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stderr == "", out.stderr
    # the check itself can fail: a missing ExecStart binary is reported
    (root / sys.prefix.lstrip("/") / "bin/pothole").unlink()
    out = subprocess.run(
        [exe, "verify", f"--root={root}", "pothole-tracker.service"], capture_output=True, text=True, timeout=60
    )
    assert "is not executable" in out.stderr


def exposure(exe: str, root: Path, unit: str) -> float:
    out = subprocess.run(
        [exe, "security", "--offline=true", f"--root={root}", "--no-pager", unit],
        capture_output=True,
        text=True,
        timeout=60,
    )
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", out.stdout + out.stderr)
    assert m, out.stdout + out.stderr
    return float(m.group(1))


def test_security_exposure_at_most_2_5(tmp_path: Path, full_config: Path) -> None:
    exe = systemd_analyze()
    root, res = install_tree(tmp_path, full_config)
    assert res.returncode == 0, res.stderr
    make_verifiable(root)
    table = {u: exposure(exe, root, u) for u in unit_names(full_config) if u.endswith(".service")}
    print("\nunit exposure\n" + "\n".join(f"{u} {e:.1f}" for u, e in table.items()))
    assert len(table) == 9
    worst = {u: e for u, e in table.items() if e > MAX_EXPOSURE}
    assert not worst, worst


def test_units_give_way_as_edge_priority_says() -> None:
    """Each unit's Nice= is the niceness edge/priority.py gives its process (the simulated runs apply the same
    table): the camera services and sync give way, fusion and the drivers do not."""
    from edge.priority import NICE, nice_of

    units = Path(__file__).resolve().parents[1] / "systemd"
    seen = set()
    for unit in sorted(units.glob("pothole-*.service")):
        stem = unit.name.removeprefix("pothole-").removesuffix(".service").removesuffix("@")
        process = f"service-{stem}" if not stem.startswith("driver-") else stem
        nice = re.findall(r"^Nice=(-?\d+)$", unit.read_text(), flags=re.M)
        assert (int(nice[0]) if nice else 0) == nice_of(process), unit.name
        seen.add(process)
    assert set(NICE) <= seen
    assert nice_of("service-fusion") == 0 and nice_of("service-mono") > 0


CHILD_THREADS_NICE = """
import os, threading
seen = {}
t = threading.Thread(target=lambda: seen.update(t=os.getpriority(os.PRIO_PROCESS, threading.get_native_id())))
t.start(); t.join()
print(os.getpriority(os.PRIO_PROCESS, 0), seen["t"])
"""


def test_nice_in_child_lowers_every_thread_of_a_child_and_leaves_fusion_alone() -> None:
    from edge.priority import nice_in_child

    base = os.getpriority(os.PRIO_PROCESS, 0)
    for name, want in (("service-mono", min(base + 5, 19)), ("service-fusion", base)):
        out = subprocess.run(
            [sys.executable, "-c", CHILD_THREADS_NICE], preexec_fn=nice_in_child(name), capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr
        main, thread = (int(v) for v in out.stdout.split())
        assert (main, thread) == (want, want), name
