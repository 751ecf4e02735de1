"""The earlier frame for motion depth, chosen from the frames actually held by the distance driven since each.

Motion depth needs a baseline: the distance the camera moved between the earlier frame and the current one
(parallax grows with it; too long and the road's look changes, too short and 50 mm is lost in the flow noise).
The frame whose travelled distance is nearest ``baseline_m`` (by ratio) wins, within
[MIN_FRACTION x baseline_m, max_baseline_m]; the frame rate is never assumed, so a camera at 30 FPS gives
1.3-1.5 m (3 frames at 30 mph, 2 at 50 mph) and one at 5 FPS the previous frame (2.7 m at 30 mph, 4.5 m at 50 mph).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from services.mono_pipeline.odometry import Odometry

MIN_FRACTION = 0.2  # shorter baselines than this fraction of baseline_m are noise (a vehicle standing still)


def choose_earlier(
    stamp_ns: int, stamps: Iterable[int], odo: Odometry, baseline_m: float, max_baseline_m: float
) -> int | None:
    """The stamp among ``stamps`` (frames held, any order) whose distance driven until ``stamp_ns`` is nearest
    ``baseline_m`` by ratio, within [MIN_FRACTION x baseline_m, max_baseline_m]; None when none is (or the
    odometry does not cover it)."""
    best: tuple[float, int] | None = None
    for s in stamps:
        if s >= stamp_ns:
            continue
        mo = odo.motion(s, stamp_ns)
        if mo is None:
            continue
        d = mo.distance
        if not MIN_FRACTION * baseline_m <= d <= max_baseline_m:
            continue
        cost = abs(math.log(d / baseline_m))
        if best is None or cost < best[0] or (cost == best[0] and s > best[1]):
            best = (cost, s)
    return None if best is None else best[1]
