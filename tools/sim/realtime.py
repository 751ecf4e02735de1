"""How the vehicle's processes kept up on a simulated run, from the last Health each one published (its
``realtime`` counters, edge/messages/health.py ``RealTime``): per process, per drive and over an evaluation.

A process that reported no counters is ``None`` (null in JSON), never 0, and every total it would enter is
``None`` too: 0 means 0. Sweeps: the Velodyne driver(s) count what they ``published`` and fusion what it
``processed``; every sweep published and not processed is lost wherever it was lost (a latest-wins scan that
never arrived, a FIFO overflow, a sequence gap, a backlog left at stop), so ``sweeps_dropped`` is
``published - processed``, and at least fusion's own ``dropped``. Frames are the mono service's (the camera
pipeline that is scored); every process's own counters are in the per-process rows. Pure functions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from edge.messages import Health

FUSION = "service-fusion"
MONO = "service-mono"
VELODYNE_PREFIX = "driver-velodyne-"
COUNTS = ("received", "processed", "dropped", "shed", "published")

Row = dict[str, Any]


def process_realtime(health: Health | None) -> Row | None:
    """A process's counters from its last Health (``final``: from its stop message); None without any."""
    if health is None or health.realtime is None:
        return None
    rt = health.realtime
    row: Row = {"unit": rt.unit, **{k: int(getattr(rt, k)) for k in COUNTS}}
    row["lag_max_s"] = round(float(rt.lag_max_s), 3)
    row["final"] = health.state == "stopping"
    return row


def drive_realtime(processes: Iterable[str], last: Mapping[str, Health]) -> dict[str, Row | None]:
    """Every process of a drive (those started and those that reported health) with its counters or None."""
    return {name: process_realtime(last.get(name)) for name in sorted(set(processes) | set(last))}


def sweeps(realtime: Mapping[str, Row | None]) -> tuple[int | None, int | None]:
    """(published, dropped) sweeps of one drive; (None, None) when fusion or a Velodyne driver has no counters."""
    fusion = realtime.get(FUSION)
    lidars = [row for name, row in realtime.items() if name.startswith(VELODYNE_PREFIX)]
    if fusion is None or not lidars or any(row is None for row in lidars):
        return None, None
    published = sum(int(row["published"]) for row in lidars if row is not None)
    return published, max(0, int(fusion["dropped"]), published - int(fusion["processed"]))


def drive_summary(realtime: Mapping[str, Row | None]) -> Row:
    """One drive's headline figures: sweeps published and dropped, the mono service's frames, the worst lag."""
    published, dropped = sweeps(realtime)
    mono = realtime.get(MONO)
    lags = [float(row["lag_max_s"]) for row in realtime.values() if row is not None]
    return {
        "sweeps_published": published,
        "sweeps_dropped": dropped,
        "frames_received": None if mono is None else int(mono["received"]),
        "frames_processed": None if mono is None else int(mono["processed"]),
        "frames_shed": None if mono is None else int(mono["shed"]),
        "lag_max_s": max(lags) if lags else None,
    }


def _total(values: Sequence[Any]) -> int | None:
    """The sum, or None when there is nothing to add or any value is unknown."""
    if not values or any(v is None for v in values):
        return None
    return int(sum(values))


def by_process(drives: Sequence[Mapping[str, Row | None]]) -> dict[str, Row | None]:
    """Each process's counters summed over the drives that reported them (``drives``: how many did), its worst
    lag; None for a process that reported none on any drive."""
    names = sorted({name for d in drives for name in d})
    out: dict[str, Row | None] = {}
    for name in names:
        rows: list[Row] = [r for d in drives if (r := d.get(name)) is not None]
        if not rows:
            out[name] = None
            continue
        agg: Row = {"unit": rows[0]["unit"], **{k: sum(int(r[k]) for r in rows) for k in COUNTS}}
        agg["lag_max_s"] = max(float(r["lag_max_s"]) for r in rows)
        agg["drives"] = len(rows)
        out[name] = agg
    return out


def summarise(drives: Sequence[Mapping[str, Row | None]], cpus: int, confined: bool, hog: bool) -> Row:
    """``realtime_summary`` of an evaluation: the drives' headline figures added up (None when any drive's is
    unknown), the worst lag, the vehicle's CPU count (``confined``: by --cpus), whether a hog ran beside it,
    and every process's counters over all drives."""
    per = [drive_summary(d) for d in drives]
    lags = [s["lag_max_s"] for s in per if s["lag_max_s"] is not None]
    return {
        **{
            k: _total([s[k] for s in per])
            for k in ("sweeps_published", "sweeps_dropped", "frames_received", "frames_processed", "frames_shed")
        },
        "lag_max_s": max(lags) if lags else None,
        "cpus": cpus,
        "confined": confined,
        "hog": hog,
        "by_process": by_process(drives),
    }


def too_slow_warning(summary: Mapping[str, Any]) -> str | None:
    """The line that tells a user a run lost sweeps to a slow or busy computer (not to a bad pipeline); None
    when no sweep was dropped or the count is unknown."""
    dropped, published = summary.get("sweeps_dropped"), summary.get("sweeps_published")
    if not isinstance(dropped, int) or dropped <= 0:
        return None
    fusion = (summary.get("by_process") or {}).get(FUSION) or {}
    lag = fusion.get("lag_max_s")
    parts = [f"this computer was too slow: {dropped} of {published} LiDAR sweeps dropped"]
    if isinstance(lag, int | float):
        parts.append(f", fusion lagged its sensors by up to {lag:.1f} s")
    frames, processed = summary.get("frames_received"), summary.get("frames_processed")
    if isinstance(frames, int) and isinstance(processed, int):
        parts.append(f", mono processed {processed} of {frames} frames")
    parts.append(
        f" (the vehicle had {summary.get('cpus')} CPU(s)"
        + (" beside a CPU hog" if summary.get("hog") else "")
        + "); the road under the lost sweeps was never looked at, so missed potholes there say nothing about the "
        "pipeline: close other programs, or see docs/sim.md"
    )
    return "".join(parts)
