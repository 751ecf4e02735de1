"""tools/sim/placed.py: a pipeline's recorded finals placed by the drive's true pose (no GNSS, no tracker)."""

from __future__ import annotations

import msgspec
import numpy as np
from tracker_sim import observation

from edge.messages import Array, Observation
from tools.sim import matcher, truth
from tools.sim.placed import TruePose, placed_by_truth
from tools.sim.scenario import random_scenario
from tools.sim.surface import Surface

WALL_S = 1_765_000_000.0  # drive time 0 on the rebased device clocks


def _at(o: Observation, x: float, y: float, stamp_s: float) -> Observation:
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    outline = np.stack([x + 0.2 * np.cos(ang), y + 0.2 * np.sin(ang)], axis=1).astype(np.float32)
    return msgspec.structs.replace(
        o, position_m=(x, y, 0.0), outline_m=Array.from_numpy(outline), stamp_ns=round(stamp_s * 1e9)
    )


def test_finals_are_placed_by_the_true_pose_at_their_stamp() -> None:
    sc = random_scenario(3, 7, 30.0, length_m=60.0)
    tr = truth.build(Surface(sc))
    tp = TruePose.of(sc)
    msgs: list[Observation] = []
    for k, p in enumerate(tr["potholes"]):
        t = 0.5 + 0.7 * k  # seen from wherever the vehicle was then (tens of metres away, at an angle)
        e, n = tp.anchor.to_enu(p["lat"], p["lon"])
        x, y = tp.vehicle(t, float(e), float(n))
        base = observation(0, 0.0, (0.0, 0.0), track_id=k + 1, status="final")
        msgs.append(_at(base, x + 0.6, y, WALL_S + t))  # a first final, 0.6 m off ...
        msgs.append(_at(base, x, y, WALL_S + t))  # ... updated: the last final counts
        msgs.append(_at(observation(0, 0.0, (0.0, 0.0), track_id=k + 1), x + 5.0, y, WALL_S + t))  # provisional
        msgs.append(
            _at(
                observation(0, 0.0, (0.0, 0.0), track_id=k + 1, pipeline="mono", status="final"), x - 5.0, y, WALL_S + t
            )
        )
    found = placed_by_truth(sc, msgs, "fusion", WALL_S, tp)
    res = matcher.match(tr, found)
    assert len(found) == len(tr["potholes"]) == len(res.pairs) and res.false_positives == 0
    assert max(p.position_err_m for p in res.pairs) < 0.02
    assert all(p.shape_iou is not None for p in res.pairs)
    mono = placed_by_truth(sc, msgs, "mono", WALL_S, tp)
    assert len(mono) == len(tr["potholes"]) and not matcher.match(tr, mono).pairs  # 5 m behind: none matched
    late = placed_by_truth(sc, msgs, "fusion", WALL_S - 0.5, tp)  # drive time 0 taken 0.5 s early: ~6.7 m off
    assert not matcher.match(tr, late).pairs
