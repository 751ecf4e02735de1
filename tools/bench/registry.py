"""The benchmark registry.

A benchmark is a function with no arguments that returns a :class:`BenchReport`. It is registered with
``@register("group.name")`` in a module of ``tools/bench/`` (one module per thing measured, named for it);
:func:`all_benchmarks` imports those modules, only when it is called. Every report carries the measured samples'
median, p95 and p99 and the same statistics for a baseline run in the same process, so a figure is always read as a
ratio (machines are noisy; tests never assert timings).
"""

from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

BenchFn = Callable[[], "BenchReport"]

_REGISTRY: dict[str, BenchFn] = {}
BENCH_PACKAGE = "tools.bench"
BENCH_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class Stats:
    """Summary of repeated timings, in seconds (or in ``unit`` when the benchmark says so)."""

    median: float
    p95: float
    n: int
    p99: float | None = None  # None: not computed (a constant budget); the JSON then carries the p95 here too

    def as_dict(self) -> dict[str, float | int]:
        return {
            "median": self.median,
            "p95": self.p95,
            "n": self.n,
            "p99": self.p99 if self.p99 is not None else self.p95,
        }


@dataclass
class BenchReport:
    """One benchmark's result: the measured figure, its baseline and their ratio."""

    name: str
    what: str
    measured: Stats
    baseline_name: str
    baseline: Stats
    unit: str = "s"
    figures: dict[str, Any] = field(default_factory=dict)

    @property
    def ratio(self) -> float:
        """measured median / baseline median (below 1: faster or cheaper than the baseline)."""
        if self.baseline.median == 0:
            return float("inf")
        return self.measured.median / self.baseline.median

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "what": self.what,
            "unit": self.unit,
            "measured": self.measured.as_dict(),
            "baseline_name": self.baseline_name,
            "baseline": self.baseline.as_dict(),
            "ratio": self.ratio,
            "figures": self.figures,
        }


def stats(samples: list[float] | np.ndarray) -> Stats:
    """Median, 95th and 99th percentile of samples."""
    arr = np.asarray(samples, dtype=float)
    if arr.size == 0:
        raise ValueError("stats() needs at least one sample")
    return Stats(
        median=float(np.median(arr)),
        p95=float(np.percentile(arr, 95)),
        n=int(arr.size),
        p99=float(np.percentile(arr, 99)),
    )


def measure(fn: Callable[[], object], repeat: int = 20, warmup: int = 2) -> Stats:
    """Time ``fn`` ``repeat`` times (after ``warmup`` calls) with a monotonic clock."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return stats(samples)


def constant(value: float) -> Stats:
    """A fixed budget (e.g. the 100 ms sweep period) used as a baseline."""
    return Stats(median=value, p95=value, n=1, p99=value)


def register(name: str) -> Callable[[BenchFn], BenchFn]:
    """Decorator adding a benchmark to the registry under ``name`` (unique)."""

    def deco(fn: BenchFn) -> BenchFn:
        if name in _REGISTRY and _REGISTRY[name] is not fn:
            raise ValueError(f"benchmark {name!r} registered twice")
        _REGISTRY[name] = fn
        return fn

    return deco


def _discover() -> None:
    """Import every module of tools/bench (a module that registers nothing, like this one, costs an import)."""
    for info in pkgutil.iter_modules([str(BENCH_DIR)], prefix=BENCH_PACKAGE + "."):
        importlib.import_module(info.name)


def all_benchmarks() -> dict[str, BenchFn]:
    """Every registered benchmark, by name, sorted."""
    _discover()
    return dict(sorted(_REGISTRY.items()))
