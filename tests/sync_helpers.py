"""Helpers of the sync tests: queues built with the real Queue API, the CLI run as a process, comparisons."""

from __future__ import annotations

import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from edge.queue import DriveTrack, PotholeRecord, Provenance, Queue

ROOT = Path(__file__).resolve().parents[1]
LAT0, LON0 = 48.137, 11.575
M_PER_DEG_LAT = 111_320.0


def fast_dir() -> Path:
    """A scratch folder on tmpfs when there is one (synchronous=FULL fsyncs are free there)."""
    base = Path("/dev/shm") if Path("/dev/shm").is_dir() and os.access("/dev/shm", os.W_OK) else None
    return Path(tempfile.mkdtemp(prefix="pothole-sync-", dir=str(base) if base else None))


def offset(lat: float, lon: float, east_m: float, north_m: float) -> tuple[float, float]:
    return (
        lat + north_m / M_PER_DEG_LAT,
        lon + east_m / (M_PER_DEG_LAT * math.cos(math.radians(lat))),
    )


def truth_positions(n: int, spacing_m: float = 12.0) -> list[tuple[float, float]]:
    """n physical potholes on a grid spacing_m apart."""
    cols = max(1, int(math.sqrt(n)))
    return [offset(LAT0, LON0, (i % cols) * spacing_m, (i // cols) * spacing_m) for i in range(n)]


def provenance(seed: int = 0) -> Provenance:
    return Provenance(
        software_version="0.1.0",
        config_hash=f"cfg{seed}",
        calibration_hash="cal1",
        model_hash="model1",
        pipelines=["fusion", "mono"],
        clock="gnss",
        clock_synced=True,
        georef="gnss",
    )


def record(i: int, lat: float, lon: float, rng: random.Random, drive: str = "drive-1") -> PotholeRecord:
    depth = rng.uniform(0.01, 0.09)
    return PotholeRecord(
        lat_deg=lat,
        lon_deg=lon,
        position_sigma_m=rng.uniform(0.1, 0.6),
        first_seen_ns=1_700_000_000_000_000_000 + i * 1_000_000_007,
        last_seen_ns=1_700_000_000_000_000_000 + i * 1_000_000_007 + 123_456_789,
        observations=rng.randint(1, 9),
        pipelines=["fusion"] if i % 3 else ["fusion", "mono"],
        drive_id=drive,
        depth_max_m=depth,
        depth_mean_m=depth * 0.6,
        area_m2=rng.uniform(0.05, 1.0),
        volume_m3=rng.uniform(0.0005, 0.02),
        length_m=rng.uniform(0.2, 1.2),
        width_m=rng.uniform(0.2, 1.0),
        severity_fhwa="low" if depth < 0.025 else ("moderate" if depth <= 0.05 else "high"),
        severity_astm="M",
        score=rng.uniform(0, 1),
        outline_enu_m=[[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]],
    )


def build_queue(
    path: Path,
    positions: list[tuple[float, float]],
    targets: list[str],
    *,
    seed: int = 1,
    noise_m: float = 0.0,
    evidence_every: int = 0,
    tracks: int = 1,
    updates: int = 0,
) -> Path:
    """A queue written through Queue.write: one record per position (jittered by noise_m), ``updates`` of
    them revised once more (a second pass), ``tracks`` drive tracks."""
    rng = random.Random(seed)
    with Queue(path, targets=targets) as q:
        uuids = []
        for i, (lat, lon) in enumerate(positions):
            la, lo = offset(lat, lon, rng.gauss(0, noise_m), rng.gauss(0, noise_m)) if noise_m else (lat, lon)
            jpeg = (
                b"\xff\xd8\xff\xe0" + bytes(rng.randrange(256) for _ in range(64))
                if evidence_every and i % evidence_every == 0
                else None
            )
            uuids.append(q.write(record(i, la, lo, rng), [], provenance(seed), evidence_jpeg=jpeg).uuid)
        for u in uuids[:updates]:
            p = q.get(u)
            assert p is not None
            rec = record(0, p.lat_deg, p.lon_deg, rng, drive="drive-2")
            rec.uuid = u
            q.write(rec, [], provenance(seed))
        for t in range(tracks):
            pts = [
                (1_700_000_000_000_000_000 + (t * 100 + k) * 10**8, *offset(LAT0, LON0, 0, t * 50 + k))
                for k in range(20)
            ]
            q.add_drive_track(DriveTrack(f"drive-{t}", pts, 2.5))
    return path


def copy_queue(src: Path, dst: Path) -> Path:
    shutil.copy2(src, dst)
    for ext in ("-wal", "-shm"):
        if Path(f"{src}{ext}").exists():
            shutil.copy2(f"{src}{ext}", f"{dst}{ext}")
    return dst


def sync_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "edge", "sync", *args]


def run_sync(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(sync_cmd(*args), cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def queue_rows(path: Path) -> dict[str, Any]:
    with Queue(path, readonly=True) as q:
        return {p.uuid: p for p in q.potholes()}


def outbox_states(path: Path, target: str, table: str = "outbox") -> dict[str, int]:
    with Queue(path, readonly=True) as q:
        return {
            str(s): int(n)
            for s, n in q.conn.execute(
                f"SELECT state, count(*) FROM {table} WHERE target = ? GROUP BY state", (target,)
            )
        }


def delivered_keys(path: Path, target: str) -> list[tuple[str, int]]:
    with Queue(path, readonly=True) as q:
        return [
            (str(u), int(r))
            for u, r in q.conn.execute(
                "SELECT pothole_uuid, revision FROM outbox WHERE target = ? AND state = 'delivered'", (target,)
            )
        ]


REPORT_SQL = (
    "SELECT uuid::text, vehicle, revision, ST_X(geom), ST_Y(geom), ST_SRID(geom), position_sigma_m, depth_max_m, "
    "depth_mean_m, area_m2, volume_m3, length_m, width_m, severity_fhwa, severity_astm, score, status, observations, "
    "passes_seen, passes_not_seen, not_seen_streak, first_seen_ns, last_seen_ns, created_ns, updated_ns, drive_id, "
    "pipelines, outline_enu_m, provenance, pothole_id, updated_at, evidence_jpeg FROM pothole_report ORDER BY uuid"
)


def expected_report(p: Any, vehicle: str) -> tuple[Any, ...]:
    """What pothole_report must hold for a queue row (REPORT_SQL's columns up to drive_id, pipelines, outline)."""
    return (
        p.uuid,
        vehicle,
        p.revision,
        p.lon_deg,
        p.lat_deg,
        4326,
        p.position_sigma_m,
        p.depth_max_m,
        p.depth_mean_m,
        p.area_m2,
        p.volume_m3,
        p.length_m,
        p.width_m,
        p.severity_fhwa,
        p.severity_astm,
        p.score,
        p.status,
        p.observations,
        p.passes_seen,
        p.passes_not_seen,
        p.not_seen_streak,
        p.first_seen_ns,
        p.last_seen_ns,
        p.created_ns,
        p.updated_ns,
        p.drive_id,
        p.pipelines,
        p.outline_enu_m,
    )


def assert_reports_match_queue(rows: list[tuple[Any, ...]], queue: Path, vehicle: str) -> None:
    """Every queued pothole exactly once in pothole_report, every field equal to the queue's."""
    want = queue_rows(queue)
    uuids = [r[0] for r in rows]
    assert len(uuids) == len(set(uuids)), "a report appears twice"
    assert sorted(uuids) == sorted(want), f"{len(set(want) - set(uuids))} missing, {len(set(uuids) - set(want))} extra"
    for r in rows:
        exp = expected_report(want[r[0]], vehicle)
        assert tuple(r[: len(exp)]) == exp, f"report {r[0]} differs from the queue"
        prov = r[len(exp)]
        assert prov["config_hash"].startswith("cfg") and prov["clock_synced"] is True
        assert r[len(exp) + 1] is not None, f"report {r[0]} was not merged into a pothole"
