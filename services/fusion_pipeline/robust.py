"""The median of the robust fits (ground plane, sliding road planes), without np.median's overhead.

``np.median`` partitions for the middle element(s) and once more for the last one (to find a NaN), then averages
through ``np.mean``; on the few thousand residuals of a fit that is 2-4 times the partition itself. The values
here are finite (residuals of observed points), and the result is np.median's, bit for bit: the middle order
statistic, or the two middle ones added and halved.
"""

from __future__ import annotations

import numpy as np


def median(v: np.ndarray) -> float:
    """The median of a non-empty 1-D array of finite values (np.median's value)."""
    n = v.size
    k = n // 2
    if n % 2:
        return float(np.partition(v, k)[k])
    p = np.partition(v, (k - 1, k))
    return float((p[k - 1] + p[k]) / 2)
