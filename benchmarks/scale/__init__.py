"""The scale benchmark's parts; ``benchmarks/bench_scale.py`` is its entry point and command line.

points (what runs) -> patches (node-process patches) -> proc_sampler and run (running a point) -> analysis
(one row per point) -> tables and section (the RESULTS.md text).
"""
