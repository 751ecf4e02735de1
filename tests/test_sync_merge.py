"""The cross-vehicle merge into `pothole`: two vehicles' queues that saw the same potholes, synced in either
order and concurrently, give one row per physical pothole listing both UUIDs, and the same rows."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pg_server
import pytest
from pg_server import Db
from sync_helpers import ROOT, build_queue, offset, queue_rows, run_sync, sync_cmd, truth_positions

from tools.sync.pg_merge import groups, link

pg_cluster = pg_server.pg_cluster
pg_db = pg_server.pg_db

N_SINGLE = 120
N_PAIRS = 10  # clusters of two potholes 0.6 m apart (inside the 1.5 m gate)

CANON = (
    "SELECT report_uuids::text[], vehicles, report_count, round(ST_X(geom)::numeric, 10), "
    "round(ST_Y(geom)::numeric, 10), position_sigma_m, freshest_report::text, status, depth_max_m, severity_fhwa, "
    "observations, first_seen_ns, last_seen_ns FROM pothole ORDER BY report_uuids"
)


def _truth() -> list[tuple[float, float]]:
    pts = truth_positions(N_SINGLE, 12.0)
    for k in range(N_PAIRS):
        lat, lon = offset(pts[0][0], pts[0][1], -40.0 - 12.0 * k, -30.0)
        pts += [(lat, lon), offset(lat, lon, 0.6, 0.0)]
    return pts


@pytest.fixture(scope="module")
def vehicle_queues(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("vehicles")
    truth = _truth()
    return {
        v: build_queue(d / f"{v}.sqlite", truth, ["agency"], seed=seed, noise_m=0.05, tracks=1)
        for v, seed in (("A", 101), ("B", 202))
    }


def _truth_index(queue: Path) -> dict[str, int]:
    """uuid -> index of the physical pothole (records were written in truth order, first_seen increasing)."""
    rows = sorted(queue_rows(queue).values(), key=lambda p: p.first_seen_ns)
    return {p.uuid: i for i, p in enumerate(rows)}


def _args(db: Db, queue: Path, vehicle: str) -> list[str]:
    return ["--to", db.url, "--queue", str(queue), "--vehicle", vehicle, "--batch", "25"]


def _copy(queues: dict[str, Path], tmp_path: Path, tag: str) -> dict[str, Path]:
    import shutil

    out = {}
    for v, src in queues.items():
        out[v] = tmp_path / f"{tag}-{v}.sqlite"
        shutil.copy2(src, out[v])
    return out


def _check(db: Db, queues: dict[str, Path]) -> list[tuple[Any, ...]]:
    idx = {v: _truth_index(q) for v, q in queues.items()}
    n = N_SINGLE + 2 * N_PAIRS
    assert db.query("SELECT count(*), sum(report_count) FROM pothole") == [(n, 2 * n)]
    assert db.query("SELECT count(*) FROM pothole_report WHERE pothole_id IS NULL") == [(0,)]
    rows = db.query(CANON)
    for row in rows:
        uuids, vehicles = row[0], row[1]
        assert vehicles == ["A", "B"], row
        a = next(u for u in uuids if u in idx["A"])  # type: ignore[attr-defined]
        b = next(u for u in uuids if u in idx["B"])  # type: ignore[attr-defined]
        assert idx["A"][a] == idx["B"][b], f"two different physical potholes were merged ({db.name})"
    return rows


def test_sequential_either_order_and_concurrent_agree(
    pg_cluster: Any, vehicle_queues: dict[str, Path], tmp_path: Path
) -> None:
    results = []
    for order in (("A", "B"), ("B", "A")):
        db = pg_server.new_db(pg_cluster)
        qs = _copy(vehicle_queues, tmp_path, "".join(order))
        for v in order:
            res = run_sync(*_args(db, qs[v], v), env=db.env)
            assert res.returncode == 0, res.stderr
        results.append(_check(db, qs))
    db = pg_server.new_db(pg_cluster)
    qs = _copy(vehicle_queues, tmp_path, "both")
    procs = [
        subprocess.Popen(sync_cmd(*_args(db, qs[v], v)), cwd=ROOT, env=db.env, stderr=subprocess.PIPE, text=True)
        for v in qs
    ]
    for p in procs:
        _out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    results.append(_check(db, qs))
    assert results[0] == results[1] == results[2]


def test_same_vehicle_never_merged(pg_db: Db, vehicle_queues: dict[str, Path], tmp_path: Path) -> None:
    """Vehicle A alone: its cluster pairs 0.6 m apart stay two potholes (the tracker decided so)."""
    qs = _copy(vehicle_queues, tmp_path, "alone")
    res = run_sync("--to", pg_db.url, "--queue", str(qs["A"]), "--vehicle", "A", env=pg_db.env)
    assert res.returncode == 0, res.stderr
    n = N_SINGLE + 2 * N_PAIRS
    assert pg_db.query("SELECT count(*), max(report_count) FROM pothole") == [(n, 1)]


def test_links_are_mutual_nearest_neighbours_across_vehicles() -> None:
    vehicle = {"a1": "A", "a2": "A", "b1": "B", "b2": "B", "c1": "C"}
    pairs = [("a1", "b1", 0.2), ("a2", "b1", 0.5), ("a2", "b2", 0.3), ("a1", "b2", 0.6), ("b2", "c1", 1.4)]
    # a2's nearest B is b2 and b2's nearest A is a2; b2 - c1 is mutual too (the only candidates)
    assert link(vehicle, pairs) == [("a1", "b1"), ("a2", "b2"), ("b2", "c1")]
    assert groups(vehicle, link(vehicle, pairs)) == [["a1", "b1"], ["a2", "b2", "c1"]]
    assert groups(["x"], []) == [["x"]]
