"""The benchmarks: `pothole bench` (:mod:`tools.bench.cli`) runs every one registered in a module of this folder
(:mod:`tools.bench.registry`), each beside its baseline. Nothing in edge/, drivers/ or services/ imports them."""
