"""Cloud loader (PLY, PCD, .npy), the grid helpers and the `pothole measure` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from geometry_synth import Shape, road_cloud

from edge.cli.main import main
from edge.geometry.cloud_io import read_cloud, write_ply
from edge.geometry.errors import CloudFormatError
from edge.geometry.grid import choose_grid_m, depth_orthoimage, vectorise

PTS = np.array([[0.0, 1.0, 2.0], [3.5, -4.25, 5.0], [6.0, 7.0, -8.5]])
COL = np.array([[255, 0, 10], [1, 2, 3], [9, 8, 7]], dtype=np.uint8)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_roundtrip(tmp_path: Path, binary: bool) -> None:
    f = tmp_path / "c.ply"
    write_ply(f, PTS, COL, binary=binary)
    c = read_cloud(f)
    assert c.points == pytest.approx(PTS)
    assert c.colors is not None and (c.colors == COL).all()


def test_ply_big_endian_and_truncated(tmp_path: Path) -> None:
    f = tmp_path / "be.ply"
    hdr = (
        b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\nproperty double y\n"
        b"property double z\nend_header\n"
    )
    f.write_bytes(hdr + PTS.astype(">f8").tobytes())
    assert read_cloud(f).points == pytest.approx(PTS)
    f.write_bytes(hdr + PTS.astype(">f8").tobytes()[:-1])
    with pytest.raises(CloudFormatError, match="need"):
        read_cloud(f)


def test_pcd_ascii_and_binary(tmp_path: Path) -> None:
    head = "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nPOINTS 3\n"
    fa = tmp_path / "a.pcd"
    fa.write_text(head + "DATA ascii\n" + "\n".join(" ".join(str(v) for v in r) for r in PTS) + "\n")
    assert read_cloud(fa).points == pytest.approx(PTS)
    fb = tmp_path / "b.pcd"
    fb.write_bytes((head + "DATA binary\n").encode() + PTS.astype("<f4").tobytes())
    assert read_cloud(fb).points == pytest.approx(PTS)
    fc = tmp_path / "c.pcd"
    fc.write_bytes((head + "DATA binary_compressed\n").encode() + b"\0" * 16)
    with pytest.raises(CloudFormatError, match="binary_compressed"):
        read_cloud(fc)


def test_npy_and_errors(tmp_path: Path) -> None:
    f = tmp_path / "c.npy"
    np.save(f, PTS)
    assert read_cloud(f).points == pytest.approx(PTS)
    np.save(f, np.zeros((4, 2)))
    with pytest.raises(CloudFormatError, match=r"\(N, 3\)"):
        read_cloud(f)
    with pytest.raises(CloudFormatError, match="no such file"):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(CloudFormatError, match="extension"):
        read_cloud(tmp_path / "x.xyz")


def test_grid_median_rule_and_orthoimages() -> None:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 2, 30000), rng.uniform(0, 1, 30000), rng.normal(0, 0.001, 30000)])
    m = choose_grid_m(pts[:, 0], pts[:, 1])
    grid, idx = vectorise(pts, colors=np.tile([10, 200, 30], (30000, 1)))
    assert grid.shape[0] == m
    assert np.median(grid.count[grid.count > 0]) >= 3
    grid_finer, _ = vectorise(pts, m=int(m * 1.3))
    assert np.median(grid_finer.count[grid_finer.count > 0]) < 3  # M is (about) the largest that works
    assert grid.step == pytest.approx(np.ptp(pts[:, 0]) / m)
    assert grid.rgb is not None and (grid.rgb[grid.observed] == [10, 200, 30]).all()
    img = depth_orthoimage(grid.height)
    assert img.dtype == np.uint8 and img.shape == grid.shape
    assert (idx >= 0).all()


def _cloud_file(tmp_path: Path) -> Path:
    pts, _ = road_cloud([(Shape("paraboloid", 0.25, 0.06), 0.0, 0.0)], n=30000, noise=0.001, seed=1)
    f = tmp_path / "road.npy"
    np.save(f, pts * 1000.0)  # millimetres
    return f


def test_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["measure", str(_cloud_file(tmp_path)), "--json", "--units", "mm"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(out["potholes"]) == 1
    p = out["potholes"][0]
    for key in (
        "depth_max_m",
        "depth_mean_m",
        "area_m2",
        "volume_m3",
        "length_m",
        "width_m",
        "severity_fhwa",
        "severity_astm",
    ):
        assert key in p
    assert p["depth_max_m"] == pytest.approx(0.06, abs=1.5e-3)
    assert p["severity_fhwa"] == "high" and p["severity_astm"] == "H"


def test_cli_table_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["measure", str(_cloud_file(tmp_path)), "--units", "mm", "--up", "0,0,2"]) == 0
    out = capsys.readouterr()
    assert "depth_max_mm" in out.out and out.err == ""
    assert main(["measure", str(tmp_path / "nope.ply")]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "no such file" in out.err
    assert main(["measure", str(_cloud_file(tmp_path)), "--up", "0,0"]) == 2
    assert "--up" in capsys.readouterr().err
    bad = tmp_path / "line.npy"
    np.save(bad, np.column_stack([np.arange(10.0), np.arange(10.0), np.arange(10.0)]))
    assert main(["measure", str(bad)]) == 2
    assert "collinear" in capsys.readouterr().err
