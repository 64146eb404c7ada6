# Thesis section 5.4, "Measurement of Objective Function" (figures 5.11 and 5.12).
#
# The heavily loaded feeder of figures 4.1/4.2 (case-file loads, no breaker operations) with practically zero
# irradiance at every plant, so the inverters can supply reactive power only. `pvq run objective` runs it
# twice: once with `dispatch.enabled` flipped to false (figure 5.11, no inverter support: unity power factor)
# and once as written (figure 5.12, OPF every 0.25 s).
#
# What to expect: the reactive power supplied by the utility at Bus1 (Q1) drops by roughly 1 Mvar with
# support (both 0.5 MVA inverters at ~full capacitive Q, as a loss-minimising OPF passes the load's reactive
# demand to the inverters up to their capacity); the substation P drops slightly (lower line losses).
name: objective
description: >-
  Thesis 5.4: irradiance ~0, case-file loads, no breaker operations; run with and without dispatch and
  compare the substation's Q (about 1 Mvar less with support).
network: thesis
duration_s: 2.0
real_time_factor: 0.5
clock_step_s: 0.005
telemetry_period_s: 0.02
solver_period_s: 0.02
dispatch:
  enabled: true                # the runner flips this to false for the no-support baseline
  period_s: 0.25
  first_at_s: 0.25
  monitored_loads: [4, 6]
  command_valid_for_s: 1.0
plants:
  - bus: 3
    s_rating_mva: 0.5
    irradiance_w_m2: 1         # practically zero
    temperature_c: 25
  - bus: 5
    s_rating_mva: 0.5
    irradiance_w_m2: 1
    temperature_c: 25
loads:
  - bus: 2                     # case-file load 5 MW + j1.7 Mvar, no breakers
  - bus: 4                     # case-file load 3 MW + j1.0 Mvar
  - bus: 6                     # case-file load 3 MW + j1.7 Mvar
# A CPU wake-up latency limit of 0 held while the run lasts (root; docs/architecture.md, "Scheduling"): idle
# CPUs poll instead of halting, so a command does not wait for a halted (virtual) CPU to wake up. Measured on
# these VMs: inverter command latency p99 2.5-3.8 ms with it, 10-21 ms without (benchmarks/RESULTS.md).
processes:
  cpu_latency_us: 0
