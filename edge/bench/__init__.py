"""Benchmark registry: every issue registers its benchmarks here; `pothole bench` runs them."""

from edge.bench.registry import BenchReport, Stats, all_benchmarks, measure, register, stats

__all__ = ["BenchReport", "Stats", "all_benchmarks", "measure", "register", "stats"]
