"""`pothole bench sync.postgis`: reports per second from a queue into a local PostGIS through the real sync
(claim, read, COPY + upsert + merge in one transaction per batch, mark delivered), beside a bare psycopg
COPY of the same rows into a plain table (the floor the sync's own work sits on).

PostgreSQL: POTHOLE_BENCH_PG_URL (a database the benchmark may fill; it creates a fresh one per run there
when it may CREATE DATABASE) or a throwaway cluster (tools/sync/pg_cluster.py) when Debian's PostgreSQL and
PostGIS are installed; otherwise it raises, and `pothole bench` reports an error row.
"""

from __future__ import annotations

import random
import shutil
import tempfile
import time
from pathlib import Path

import psycopg

from edge.queue import PotholeRecord, Provenance, Queue
from tools.bench.registry import BenchReport, register, stats
from tools.sync import postgis
from tools.sync.claim import Backoff
from tools.sync.pg_cluster import LocalCluster, missing_reason
from tools.sync.records import read_reports
from tools.sync.runner import Options, sync_target

N = 5000
REPEAT = 3
BATCH = 500


def _build_queue(path: Path, n: int) -> None:
    rng = random.Random(7)
    prov = Provenance("bench", "cfg", "cal", "model", ["fusion"], "gnss", True, "gnss")
    with Queue(path, targets=["bench"]) as q:
        for i in range(n):
            depth = rng.uniform(0.01, 0.09)
            q.write(
                PotholeRecord(
                    lat_deg=48.1 + (i // 100) * 6e-5,
                    lon_deg=11.5 + (i % 100) * 9e-5,
                    position_sigma_m=rng.uniform(0.1, 0.5),
                    first_seen_ns=1_700_000_000_000_000_000 + i,
                    last_seen_ns=1_700_000_000_000_000_000 + i + 10**9,
                    observations=3,
                    pipelines=["fusion"],
                    drive_id="bench",
                    depth_max_m=depth,
                    depth_mean_m=depth / 2,
                    area_m2=0.3,
                    volume_m3=0.004,
                    length_m=0.6,
                    width_m=0.5,
                    severity_fhwa="moderate",
                    severity_astm="M",
                    score=0.5,
                    outline_enu_m=[[0.1, 0.0], [0.0, 0.1], [-0.1, 0.0]],
                ),
                [],
                prov,
            )


@register("sync.postgis")
def bench_postgis() -> BenchReport:
    reason = missing_reason()
    if reason:
        raise RuntimeError(f"PostgreSQL not available: {reason}")
    work = Path(tempfile.mkdtemp(prefix="pothole-bench-sync-", dir="/dev/shm" if Path("/dev/shm").is_dir() else None))
    try:
        with LocalCluster() as cluster:
            src = work / "queue.sqlite"
            _build_queue(src, N)
            measured: list[float] = []
            baseline: list[float] = []
            for rep in range(REPEAT):
                db = f"bench{rep}"
                cluster.create_database(db)
                url = f"postgresql://postgres@/{db}?host={cluster.sock}&port={cluster.port}"
                q_path = work / f"q{rep}.sqlite"
                shutil.copy2(src, q_path)
                with Queue(q_path) as q:
                    target = postgis.PostgisTarget(url, url, merge_gate_m=1.5, evidence=False)
                    opts = Options(vehicle="bench", batch=BATCH, retries=0, backoff=Backoff(0.1), evidence=False)
                    t0 = time.perf_counter()
                    out = sync_target(q, target, opts)
                    dt = time.perf_counter() - t0
                    if out.code != 0 or out.reports != N:
                        raise RuntimeError(f"sync failed: exit {out.code} {out.error}")
                    measured.append(N / dt)
                    reports = read_reports(q.conn, [p.uuid for p in q.potholes()], "bench", evidence=False)
                with psycopg.connect(url) as conn:
                    ddl = postgis._STAGE.replace("TEMP TABLE IF NOT EXISTS pothole_sync_stage", "TABLE bare")
                    conn.execute(ddl.replace("ON COMMIT DELETE ROWS", ""))
                    conn.commit()
                    row = postgis.PostgisTarget(url, url, merge_gate_m=1.5, evidence=False)._row
                    rows = [row(r) for r in reports]
                    t0 = time.perf_counter()
                    with conn.cursor() as cur:
                        for i in range(0, len(rows), BATCH):
                            with cur.copy(f"COPY bare ({', '.join(postgis._STAGE_COLUMNS)}) FROM STDIN") as cp:
                                for r in rows[i : i + BATCH]:
                                    cp.write_row(r)
                            conn.commit()
                    baseline.append(len(rows) / (time.perf_counter() - t0))
            return BenchReport(
                name="sync.postgis",
                what=f"reports/s, {N} queued potholes -> local PostGIS, batches of {BATCH} (goal >= 2000/s)",
                measured=stats(measured),
                baseline_name="bare psycopg COPY of the same rows into a plain table, same batches",
                baseline=stats(baseline),
                unit="reports/s",
                figures={"reports": N, "batch": BATCH, "repeat": REPEAT},
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
