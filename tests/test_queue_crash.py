"""Crash safety: a writer process using Queue.write is SIGKILLed at random moments, >= 50 times.

After every kill the database opens, passes PRAGMA integrity_check, has WAL + synchronous=FULL in force,
and holds every pothole the writer printed as stored (it prints only after COMMIT returned).
"""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from edge.queue import Queue

WRITER = r"""
import sys, os
from edge.queue import Queue, PotholeRecord, ObservationRow, Provenance
q = Queue(sys.argv[1], targets=["file", "postgresql://agency"])
prov = Provenance("test", "cfg", "cal", "model", ["fusion"], "gnss", True, "gnss")
i = 0
uuids = []
print("ready", flush=True)
while True:
    i += 1
    lat, lon = 52.0 + i * 1e-5, 13.0
    obs = [ObservationRow(i * 10 + k, "fusion", "profile", "final", i, lat, lon, 0.3, "gnss", depth_max_m=0.03)
           for k in range(5)]
    rec = PotholeRecord(lat_deg=lat, lon_deg=lon, position_sigma_m=0.3, first_seen_ns=i, last_seen_ns=i,
                        observations=5, pipelines=["fusion"], drive_id=str(os.getpid()), depth_max_m=0.03,
                        uuid=uuids[i % len(uuids)] if uuids and i % 3 == 0 else None)
    r = q.write(rec, obs, prov, evidence_jpeg=os.urandom(2000 + i % 5000))
    if r.created:
        uuids.append(r.uuid)
    print("stored", r.uuid, r.revision, flush=True)
"""


def test_sigkill_while_writing_never_corrupts_or_loses(tmp_path: Path) -> None:
    db = tmp_path / "queue.sqlite"
    rng = random.Random(1234)
    logged: dict[str, int] = {}  # uuid -> the highest revision printed as stored
    kills = 0
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    t0 = time.monotonic()
    while kills < 50:
        p = subprocess.Popen([sys.executable, "-c", WRITER, str(db)], stdout=subprocess.PIPE, env=env)
        assert p.stdout is not None
        assert p.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.12))
        os.kill(p.pid, signal.SIGKILL)
        p.wait(5)
        kills += 1
        for line in p.stdout.read().decode().splitlines():
            parts = line.split()
            if len(parts) == 3 and parts[0] == "stored":
                logged[parts[1]] = max(logged.get(parts[1], 0), int(parts[2]))
        p.stdout.close()
        # the database always opens, is intact and durable-configured, and holds what was logged
        conn = sqlite3.connect(db)
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        stored = dict(conn.execute("SELECT uuid, revision FROM potholes").fetchall())
        missing = [u for u, rev in logged.items() if stored.get(u, 0) < rev]
        assert not missing, f"after kill {kills}: logged as stored but absent: {missing[:3]}"
        # every revision has its outbox rows (one per target) and its provenance: one transaction
        bad = conn.execute(
            "SELECT p.uuid FROM potholes p WHERE (SELECT count(*) FROM outbox o WHERE o.pothole_uuid = p.uuid "
            "AND o.revision = p.revision) != 2 OR NOT EXISTS (SELECT 1 FROM provenance v WHERE "
            "v.pothole_uuid = p.uuid AND v.revision = p.revision)"
        ).fetchall()
        assert not bad
        conn.close()
    assert len(logged) > 50, "the writer should have committed many records across the kills"
    with Queue(db) as q:
        pr = q.pragmas()
        assert pr["journal_mode"] == "wal" and pr["synchronous"] == 2
        assert q.integrity_check() == "ok"
    assert time.monotonic() - t0 < 60
