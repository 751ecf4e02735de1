"""The vehicle config: the shipped file is valid; every problem is reported with its key."""

from __future__ import annotations

import subprocess
import tomllib
from pathlib import Path
from typing import Any

import pytest
from harness import make_config, pothole_cmd

from edge.config import ConfigError, from_dict, load_config, shipped_config_path, to_toml


def raw() -> dict[str, Any]:
    return tomllib.loads(shipped_config_path().read_text())


def problems(tree: dict[str, Any]) -> list[str]:
    with pytest.raises(ConfigError) as err:
        from_dict(tree, "test.toml")
    return [str(p) for p in err.value.problems]


def test_shipped_config_is_valid_and_names_its_sensors() -> None:
    cfg = load_config(None)
    assert set(cfg.lidar) == {"roof"}
    assert set(cfg.camera) == {"front"}
    assert set(cfg.gnss) == {"main"}
    assert set(cfg.can) == {"vehicle"}
    assert cfg.lidar["roof"].extrinsic.rpy_deg[1] > 0  # pitched down, per the brief's LiDAR physics


def test_show_output_is_accepted_by_check(tmp_path: Path) -> None:
    out = subprocess.run(pothole_cmd("config", "show"), capture_output=True, text=True, check=True)
    assert out.stdout.startswith("schema = 1")
    f = tmp_path / "shown.toml"
    f.write_text(out.stdout)
    assert from_dict(tomllib.loads(out.stdout)) == load_config(None)
    r = subprocess.run(pothole_cmd("config", "check", str(f)), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""


def test_typo_wrong_type_and_missing_field_are_all_reported() -> None:
    tree = raw()
    tree["lidar"]["roof"]["cut_angel_deg"] = 10.0
    tree["camera"]["front"]["fps"] = "thirty"
    del tree["gnss"]["main"]["baudrate"]
    tree["can"]["vehicle"]["protocol"] = "volvo"
    found = problems(tree)
    assert any(p.startswith("lidar.roof.cut_angel_deg: unknown key") for p in found), found
    assert any(p.startswith("camera.front.fps: expected a number") for p in found), found
    assert any(p.startswith("gnss.main.baudrate: missing") for p in found), found
    expected = "can.vehicle.protocol: expected one of 'j1939', 'toyota', got 'volvo'"
    assert expected in found, found
    assert len(found) == 4


def test_sensor_fields_are_never_defaulted() -> None:
    tree = raw()
    del tree["lidar"]["roof"]["extrinsic"]
    del tree["camera"]["front"]["intrinsics"]["fx"]
    found = problems(tree)
    assert "lidar.roof.extrinsic: missing (required: a table)" in found
    assert any(p.startswith("camera.front.intrinsics.fx: missing") for p in found)


def test_cross_checks_name_the_key() -> None:
    tree = raw()
    del tree["bus"]["endpoints"]["driver-gps-main"]
    tree["lidar"]["roof"]["data_port"] = 70000
    tree["detector"] = {"enabled": True}
    tree["mono"] = {"w_depth": 0.9}
    tree.setdefault("fusion", {})["metal_brightness"] = 0.8
    found = problems(tree)
    assert any(p.startswith("bus.endpoints.driver-gps-main: missing") for p in found), found
    assert any(p.startswith("lidar.roof.data_port: port 70000") for p in found), found
    assert any(p.startswith("detector.model: required") for p in found), found
    assert any(p.startswith("mono.w_depth: the four severity weights must sum to 1") for p in found), found
    assert any(p.startswith("fusion.metal_brightness: 0.8 must be 0 (off) or above 1") for p in found), found


def test_bad_toml_and_missing_file() -> None:
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write_bad())
    with pytest.raises(ConfigError, match="file not found"):
        load_config("/nonexistent/pothole.toml")


def _write_bad() -> Path:
    import tempfile

    f = Path(tempfile.mkdtemp()) / "bad.toml"
    f.write_text("[vehicle\nid = 1\n")
    return f


def test_cli_check_exits_2_with_every_problem(tmp_path: Path) -> None:
    def patch(t: dict[str, Any]) -> None:
        t["lidar"]["roof"]["modle"] = "VLP-16"
        t["gnss"]["main"]["baudrate"] = "fast"

    good = make_config(tmp_path)
    text = good.read_text()
    bad = tmp_path / "bad.toml"
    tree = tomllib.loads(text)
    patch(tree)
    import tomli_w

    bad.write_text(tomli_w.dumps(tree))
    r = subprocess.run(pothole_cmd("config", "check", str(bad)), capture_output=True, text=True)
    assert r.returncode == 2
    assert "lidar.roof.modle: unknown key" in r.stderr
    assert "gnss.main.baudrate: expected an integer, got string 'fast'" in r.stderr
    assert r.stdout == ""
    r = subprocess.run(pothole_cmd("config", "check", str(good)), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_given_but_missing_config_is_an_error_not_a_fallback() -> None:
    r = subprocess.run(pothole_cmd("config", "show", "--config", "/nope/config.toml"), capture_output=True, text=True)
    assert r.returncode == 2
    assert "file not found" in r.stderr
    assert r.stdout == ""


def test_to_toml_round_trips() -> None:
    cfg = load_config(None)
    assert from_dict(tomllib.loads(to_toml(cfg))) == cfg
