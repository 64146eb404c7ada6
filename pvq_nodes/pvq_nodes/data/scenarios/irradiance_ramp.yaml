# Thesis section 5.2, "Test Case - Variable Irradiance" (figures 5.4-5.6).
#
# Steadily increasing irradiance at Bus3 and steadily decreasing irradiance at Bus5 while the feeder is heavily
# loaded (case-file loads, table 4.1), with the OPF dispatcher commanding Q every 0.25 s.
#
# What to expect (reduced plant model, p_rated_mw = 0.45 MW at 1000 W/m2, S = 0.5 MVA):
#   * P follows irradiance: P3 rises from ~0.02 to ~0.45 MW, P5 falls from ~0.45 to ~0.02 MW (figures 5.4, 5.5).
#   * The heavy inductive load makes the OPF ask for capacitive Q at both buses, bounded by the capability
#     sqrt(S^2 - P^2): Q3 shrinks from ~0.5 towards ~0.22 Mvar as P3 grows, Q5 grows as P5 falls (the
#     "quadrature relationship").
#   * Qcmd changes in steps every 0.25 s (first at 0.25 s) and Q follows each step within a few response
#     times (figure 5.6: Qcmd2 over Q5).
name: irradiance_ramp
description: >-
  Thesis 5.2: Bus3 irradiance ramps 50 -> 1000 W/m2 and Bus5 1000 -> 50 W/m2 over 2 s; OPF every 0.25 s.
network: thesis
duration_s: 2.0
real_time_factor: 0.5
clock_step_s: 0.005
telemetry_period_s: 0.02
solver_period_s: 0.02
dispatch:
  enabled: true
  period_s: 0.25
  first_at_s: 0.25
  monitored_loads: [4, 6]
  command_valid_for_s: 1.0
plants:
  - bus: 3
    s_rating_mva: 0.5
    irradiance_w_m2: {t_s: [0.0, 2.0], value: [50.0, 1000.0]}    # steadily increasing
    temperature_c: 25
  - bus: 5
    s_rating_mva: 0.5
    irradiance_w_m2: {t_s: [0.0, 2.0], value: [1000.0, 50.0]}    # steadily decreasing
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
