"""The cross-vehicle merge: reports of the same physical pothole from different vehicles -> one `pothole` row.

Runs inside the upload transaction, after the caller took ``pg_advisory_xact_lock(MERGE_LOCK)`` (so merges
of concurrent syncs are serialised and each sees the other's committed result). The grouping is a function
of the set of reports alone, never of the order they arrived in (docs/sync.md, "Merge rules"):

* two reports are linked when they come from different vehicles, lie within the gate (ST_Distance on
  geography, metres) and each is the other's nearest report of that vehicle within the gate (mutual
  nearest neighbours; ties by UUID). Two reports of one vehicle are never linked (its own tracker already
  decided they are two potholes, e.g. a cluster 0.5 m apart).
* a pothole = a connected group of linked reports.
* its fields: position = inverse-variance weighted mean of the report positions (weight 1/sigma^2, sigma
  >= 0.01 m, 1 m when unknown; sums in UUID order), sigma = 1/sqrt(sum of weights); first seen = min, last
  seen = max, observations = sum; report_uuids and vehicles sorted; status, measurements and severities from
  the freshest report (latest last_seen, ties by UUID), named in freshest_report.

Each batch regroups only its neighbourhood: the batch's reports, closed under "within the gate of" and
"in the same pothole as" (every link of a member lies inside it, so the local result equals the global one).
A group keeps the smallest existing pothole id among its members' potholes; potholes left empty are deleted.
"""

from __future__ import annotations

from collections.abc import Iterable

import psycopg

MAX_CLOSURE_ROUNDS = 100  # a neighbourhood wider than this many gates is regrouped in part (logged)

_NEIGHBOURS = """
SELECT DISTINCT o.uuid::text FROM pothole_report r
JOIN pothole_report o ON ST_DWithin(r.geom::geography, o.geom::geography, %(gate)s)
WHERE r.uuid = ANY(%(uuids)s::uuid[])
UNION
SELECT o.uuid::text FROM pothole_report r JOIN pothole_report o ON o.pothole_id = r.pothole_id
WHERE r.uuid = ANY(%(uuids)s::uuid[])
"""

_MEMBERS = "SELECT uuid::text, vehicle, pothole_id FROM pothole_report WHERE uuid = ANY(%(uuids)s::uuid[])"

_PAIRS = """
SELECT a.uuid::text, b.uuid::text, ST_Distance(a.geom::geography, b.geom::geography)
FROM pothole_report a
JOIN pothole_report b ON a.uuid < b.uuid AND a.vehicle <> b.vehicle
    AND ST_DWithin(a.geom::geography, b.geom::geography, %(gate)s)
WHERE a.uuid = ANY(%(uuids)s::uuid[]) AND b.uuid = ANY(%(uuids)s::uuid[])
"""

_FOUND = """
INSERT INTO pothole (geom, report_uuids, vehicles, report_count)
SELECT geom, ARRAY[uuid], ARRAY[vehicle], 1 FROM pothole_report WHERE uuid = ANY(%(uuids)s::uuid[])
RETURNING id, report_uuids[1]::text
"""

_ASSIGN = """
UPDATE pothole_report r SET pothole_id = v.pid
FROM (SELECT unnest(%(uuids)s::uuid[]) AS u, unnest(%(ids)s::bigint[]) AS pid) v
WHERE r.uuid = v.u AND r.pothole_id IS DISTINCT FROM v.pid
"""

_DROP = "DELETE FROM pothole WHERE id = ANY(%(ids)s::bigint[])"

_RECOMPUTE = """
WITH m AS (
    SELECT r.*, 1.0 / power(greatest(coalesce(r.position_sigma_m, 1.0), 0.01), 2) AS w
    FROM pothole_report r WHERE r.pothole_id = ANY(%(ids)s::bigint[])
), agg AS (
    SELECT pothole_id,
        sum(w * ST_X(geom) ORDER BY uuid) / sum(w ORDER BY uuid) AS lon,
        sum(w * ST_Y(geom) ORDER BY uuid) / sum(w ORDER BY uuid) AS lat,
        1.0 / sqrt(sum(w ORDER BY uuid)) AS sigma,
        array_agg(uuid ORDER BY uuid) AS uuids,
        array_agg(DISTINCT vehicle ORDER BY vehicle) AS vehicles,
        count(*) AS n,
        sum(observations) AS observations,
        min(first_seen_ns) AS first_ns,
        max(last_seen_ns) AS last_ns
    FROM m GROUP BY pothole_id
), fresh AS (
    SELECT DISTINCT ON (pothole_id) pothole_id, uuid, status, depth_max_m, depth_mean_m, area_m2, volume_m3,
        length_m, width_m, severity_fhwa, severity_astm, score
    FROM m ORDER BY pothole_id, last_seen_ns DESC NULLS LAST, uuid
)
UPDATE pothole p SET
    geom = ST_SetSRID(ST_MakePoint(a.lon, a.lat), 4326),
    position_sigma_m = a.sigma,
    report_uuids = a.uuids,
    vehicles = a.vehicles,
    report_count = a.n,
    observations = a.observations,
    first_seen_ns = a.first_ns,
    last_seen_ns = a.last_ns,
    first_seen = to_timestamp(a.first_ns::double precision / 1e9),
    last_seen = to_timestamp(a.last_ns::double precision / 1e9),
    freshest_report = f.uuid,
    status = f.status,
    depth_max_m = f.depth_max_m,
    depth_mean_m = f.depth_mean_m,
    area_m2 = f.area_m2,
    volume_m3 = f.volume_m3,
    length_m = f.length_m,
    width_m = f.width_m,
    severity_fhwa = f.severity_fhwa,
    severity_astm = f.severity_astm,
    score = f.score,
    updated_at = now()
FROM agg a JOIN fresh f USING (pothole_id)
WHERE p.id = a.pothole_id
"""


def link(vehicle: dict[str, str], pairs: Iterable[tuple[str, str, float]]) -> list[tuple[str, str]]:
    """Mutual nearest neighbours across vehicles: (a, b) when b is a's nearest report of b's vehicle and a is
    b's nearest of a's vehicle (pairs: (uuid, uuid, metres) within the gate, different vehicles)."""
    best: dict[tuple[str, str], tuple[float, str]] = {}  # (report, other vehicle) -> (distance, uuid)
    for a, b, d in pairs:
        for x, y in ((a, b), (b, a)):
            key = (x, vehicle[y])
            if key not in best or (d, y) < best[key]:
                best[key] = (d, y)
    out = []
    for (x, _v), (_d, y) in best.items():
        if x < y and best.get((y, vehicle[x]), (0.0, ""))[1] == x:
            out.append((x, y))
    return sorted(out)


def groups(members: Iterable[str], links: Iterable[tuple[str, str]]) -> list[list[str]]:
    """Connected components (each sorted; sorted by first member)."""
    parent = {m: m for m in members}

    def find(x: str) -> str:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in links:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    comps: dict[str, list[str]] = {}
    for m in parent:
        comps.setdefault(find(m), []).append(m)
    return sorted(sorted(c) for c in comps.values())


def _closure(cur: psycopg.Cursor[tuple[object, ...]], start: list[str], gate_m: float) -> set[str]:
    hood = set(start)
    frontier = list(start)
    for _ in range(MAX_CLOSURE_ROUNDS):
        if not frontier:
            break
        cur.execute(_NEIGHBOURS, {"gate": gate_m, "uuids": frontier})
        found = {str(r[0]) for r in cur.fetchall()} - hood
        hood |= found
        frontier = sorted(found)
    return hood


def merge(cur: psycopg.Cursor[tuple[object, ...]], changed: list[str], gate_m: float) -> tuple[int, int]:
    """Regroup the neighbourhood of the batch's new or changed reports; (reports in multi-vehicle potholes
    of the neighbourhood, potholes founded)."""
    if not changed:
        return 0, 0
    hood = sorted(_closure(cur, sorted(changed), gate_m))
    cur.execute(_MEMBERS, {"uuids": hood})
    rows = cur.fetchall()
    vehicle = {str(u): str(v) for u, v, _p in rows}
    current = {str(u): (int(p) if p is not None else None) for u, _v, p in rows}  # type: ignore[call-overload]
    cur.execute(_PAIRS, {"gate": gate_m, "uuids": hood})
    pairs = [(str(a), str(b), float(d)) for a, b, d in cur.fetchall()]  # type: ignore[arg-type]
    comps = groups(hood, link(vehicle, pairs))
    used: set[int] = set()
    target: dict[str, int | None] = {}
    founders: list[str] = []
    for comp in comps:
        ids = sorted({i for u in comp if (i := current.get(u)) is not None} - used)
        pid = ids[0] if ids else None
        if pid is None:
            founders.append(comp[0])
        else:
            used.add(pid)
        for u in comp:
            target[u] = pid
    founded: dict[str, int] = {}
    if founders:
        cur.execute(_FOUND, {"uuids": founders})
        founded = {str(u): int(pid) for pid, u in cur.fetchall()}  # type: ignore[call-overload]
    for comp in comps:
        if target[comp[0]] is None:
            for u in comp:
                target[u] = founded[comp[0]]
    uuids = sorted(target)
    cur.execute(_ASSIGN, {"uuids": uuids, "ids": [target[u] for u in uuids]})
    emptied = sorted({i for i in current.values() if i is not None} - used)
    if emptied:
        cur.execute(_DROP, {"ids": emptied})
    ids = sorted(used | set(founded.values()))
    cur.execute(_RECOMPUTE, {"ids": ids})
    merged = sum(len(c) for c in comps if len(c) > 1)
    return merged, len(founded)
