# What this machine held in real time in the benchmarks, for `pvq run --dry-run`'s warning
# (pvq_nodes/launch/capacity.py; docs/realtime-health.md "Capacity"). Re-measure and edit when the machine or
# the code's speed changes: every limit is the largest load of a run that held, per second of WALL time;
# `held` names that run in a few words (benchmarks/RESULTS.md has its figures).
measured: "2026-12-21"
machine: "Linux vm 6.18.44-fc-v4990 x86_64, AMD EPYC, 2 logical CPUs; Python 3.11.7, rclpy 9.1.2, rmw_fastrtps_cpp 9.3.3"
source: benchmarks/RESULTS.md
limits:
  # Scale: synthetic:1000, 100 plants + 40 meters, telemetry every 0.1 s at RTF 1, grouped 10 x <= 15:
  # holds (the next rung, 80 + 20 on a slowed host, had 15 telemetry gaps)
  telemetry_msgs_per_s:
    value: 1400
    held: "Scale, 140 devices at 10 Hz, RTF 1"
  # Soak: variable_load, /clock every 0.005 s at RTF 3 to 8 subscribing processes (600 samples/s x 8), 3,600 s
  # sim: holds. variable_load at RTF 4 (6,400/s) kept 12 of 100 /grid/state samples (issue 15).
  clock_deliveries_per_s:
    value: 4800
    held: "Soak, variable_load at RTF 3"
  # Scale: the 1,000-bus feeder's power flow every 0.1 s at RTF 1 (10 solves/s x 1,000 buses): holds
  bus_solves_per_s:
    value: 10000
    held: "Scale, 1,000 buses at 10 Hz, RTF 1"
  # Scale: the 1,000-bus OPF every 0.25 s at RTF 1 (4 solves/s x 1,000 buses): holds, cycle p99 19.3 ms
  opf_bus_solves_per_s:
    value: 4000
    held: "Scale, 1,000 buses at 4 Hz, RTF 1"
