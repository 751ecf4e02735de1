"""The wheel as a vehicle integrator gets it: built from a clean copy of the tree, installed into a fresh venv
outside the checkout, then `pothole install-systemd` from that venv and `systemd-analyze verify` on what it wrote.

The new venv gets the wheel alone (--no-deps); for the third-party dependencies a .pth file appends the
site-packages of the interpreter running the tests. A .pth line only adds a path (it is no site dir), so the
editable install's own hook there never runs: the project's packages come from the wheel or not at all.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from test_systemd_install import HOST_UNITS, systemd_analyze

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SHIPPED_PACKAGES = ("edge", "drivers", "services", "tools")


@dataclass
class Installed:
    """A wheel built from a clean copy of the tree and the fresh venv it is installed in."""

    wheel: Path
    venv: Path
    site: Path
    work: Path

    @property
    def python(self) -> Path:
        return self.venv / "bin/python"

    def run(self, *args: str) -> subprocess.CompletedProcess[str]:
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        return subprocess.run(args, capture_output=True, text=True, timeout=300, cwd=self.work, env=env)


def clean_copy(dest: Path) -> Path:
    """The files git would commit (tracked and new, none ignored): no .venv, build/, *.egg-info or caches,
    whose stale build/lib/ setuptools would reuse. Links stay links."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout to copy the tree from")
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
        timeout=60,
    ).stdout.decode()
    for rel in sorted(set(filter(None, listed.split("\0")))):
        src, dst = REPO / rel, dest / rel
        if not src.is_symlink() and not src.exists():
            continue  # deleted in the working tree, not yet in the index
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_symlink():
            dst.symlink_to(os.readlink(src))
        elif src.is_file():
            shutil.copy2(src, dst)
    return dest


def can_build_offline() -> bool:
    """Whether this interpreter's own setuptools can build the wheel (no isolated build env from the index)."""
    try:
        import setuptools
    except ImportError:
        return False
    major = int(setuptools.__version__.split(".")[0])
    return major >= 68 and (major >= 71 or importlib.util.find_spec("wheel") is not None)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    work = tmp_path_factory.mktemp("wheel")
    tree = clean_copy(work / "tree")
    out = work / "dist"
    isolation = ["--no-build-isolation"] if can_build_offline() else []
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", *isolation, "-w", str(out), str(tree)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = out.glob("pothole_edge-*.whl")

    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    site = Path(
        subprocess.run(
            [str(venv / "bin/python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout.strip()
    )
    pip = [sys.executable, "-m", "pip", "--python", str(venv / "bin/python"), "install", "--quiet", "--no-deps"]
    res = subprocess.run([*pip, "--no-index", str(wheel)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    # the dependencies: the test interpreter's site-packages, appended after the venv's own
    here = sysconfig.get_paths()
    deps = dict.fromkeys([here["purelib"], here["platlib"]])
    (site / "zz-test-dependencies.pth").write_text("".join(f"{p}\n" for p in deps))
    return Installed(wheel, venv, site, work)


def test_wheel_holds_the_units_and_no_benchmarks(installed: Installed) -> None:
    with zipfile.ZipFile(installed.wheel) as whl:
        names = whl.namelist()
        for unit in sorted((REPO / "systemd").iterdir()):
            assert whl.read(f"edge/units/{unit.name}") == unit.read_bytes(), unit.name
    for data in ("edge/data/sim-vehicle.toml", "edge/py.typed", "edge/processes.py", "tools/install_systemd.py"):
        assert data in names, data
    assert any(n.startswith("edge/data/dbc/") for n in names)
    assert any(n.startswith("edge/data/models/") for n in names)
    benches = [n for n in names if Path(n).name.startswith("bench_") and n.endswith(".py")]
    assert not benches, benches
    assert {n.split("/")[0] for n in names if n.endswith(".py")} == set(SHIPPED_PACKAGES)


def test_installed_venv_runs_its_own_copy(installed: Installed) -> None:
    res = installed.run(
        str(installed.python),
        "-c",
        "import edge, tools.install_systemd as t; print(edge.__file__); print(t.__file__)",
    )
    assert res.returncode == 0, res.stderr
    for line in res.stdout.split():
        path = Path(line).resolve()
        assert path.is_relative_to(installed.site.resolve()), path
        assert not path.is_relative_to(REPO), path
    assert (installed.venv / "bin/pothole").is_file()


def test_install_systemd_from_the_wheel_verifies(installed: Installed) -> None:
    root = installed.work / "root"
    config = installed.site / "edge/data/sim-vehicle.toml"  # the shipped config, as installed
    res = installed.run(
        str(installed.venv / "bin/pothole"), "install-systemd", "--root", str(root), "--config", str(config)
    )
    assert res.returncode == 0, res.stderr
    sysdir = root / "etc/systemd/system"
    for unit in (REPO / "systemd").iterdir():
        assert (sysdir / unit.name).is_file(), unit.name
    tracker = (sysdir / "pothole-tracker.service").read_text()
    assert f"ExecStart={installed.venv}/bin/pothole service tracker " in tracker
    wants = sorted(p.name for p in (sysdir / "pothole-edge.target.wants").iterdir())
    assert "pothole-tracker.service" in wants and "pothole-driver-velodyne@roof.service" in wants

    exe = systemd_analyze()
    shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    binary = root / str(installed.venv).lstrip("/") / "bin/pothole"
    binary.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(installed.venv / "bin/pothole", binary)
    names = [*wants, "pothole-sync.service", "pothole-sync.timer", "pothole-edge.target"]
    out = subprocess.run([exe, "verify", f"--root={root}", *names], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stderr == "", out.stderr


def test_units_option_still_takes_another_folder(installed: Installed) -> None:
    units = installed.work / "my-units"
    shutil.copytree(REPO / "systemd", units)
    with (units / "pothole-tracker.service").open("a") as f:
        f.write("# edited by the integrator\n")
    config = installed.site / "edge/data/sim-vehicle.toml"
    pothole = str(installed.venv / "bin/pothole")
    root = installed.work / "root-units"
    res = installed.run(pothole, "install-systemd", "--root", str(root), "--config", str(config), "--units", str(units))
    assert res.returncode == 0, res.stderr
    assert (root / "etc/systemd/system/pothole-tracker.service").read_text().endswith("# edited by the integrator\n")
    missing = installed.work / "no-such-folder"
    res = installed.run(
        pothole, "install-systemd", "--root", str(root), "--config", str(config), "--units", str(missing)
    )
    assert res.returncode == 2 and f"unit files not found: {missing}" in res.stderr
