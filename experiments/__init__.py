"""The experiments (``gfnav experiment NAME``) and benchmarks (``python -m gfnav.experiments.bench_*``),
installed as ``gfnav.experiments``."""
