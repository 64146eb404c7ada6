# Thesis section 5.3, "Test Case - Variable Load" (figures 5.7-5.10), with the timed breaker logic of
# section 4.3 / figure 4.2.
#
# Irradiance is held at practically zero so that both inverters can supply reactive power almost up to their
# rating S = 0.5 MVA. Breakers switch the loads at Bus4 and Bus6 between two dispatches:
#   * Bus4: 3 MW + j1.7 Mvar (BRK4a) until 1.1 s, then 1 MW + j0 (BRK4b): a fuse operation (figure 5.7).
#   * Bus6: 3 MW + j1.7 Mvar (BRK6a) until 0.6 s, then 3 MW - j1.2 Mvar capacitive (BRK6b): a capacitor
#     switched on (figure 5.8).
#
# What to expect at the dispatches (every 0.25 s, figures 5.9 and 5.10):
#   * 0.25 s and 0.5 s: both inverters at maximum capacitive Q (~0.5 Mvar) for the heavy nearby load.
#   * 0.75 s: first dispatch after the Bus6 change: less Q needed towards the end of the feeder.
#   * 1.0 s: no significant change.
#   * 1.25 s: first dispatch after the Bus4 change: minimal Q at Bus3, and the excess vars at the feeder end
#     drive the Bus5 inverter inductive (Q5 < 0, absorbing vars).
name: variable_load
description: >-
  Thesis 5.3: irradiance ~0 at both plants; Bus6 switches to a capacitive load at 0.6 s, Bus4 drops to
  1 MW at 1.1 s; OPF every 0.25 s.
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
    irradiance_w_m2: 1         # practically zero: Q available up to ~S
    temperature_c: 25
  - bus: 5
    s_rating_mva: 0.5
    irradiance_w_m2: 1
    temperature_c: 25
loads:
  - bus: 2                     # case-file load 5 MW + j1.7 Mvar, no breakers
  - bus: 4
    branches:
      - {breaker: BRK4a, p_mw: 3.0, q_mvar: 1.7, closed: true}
      - {breaker: BRK4b, p_mw: 1.0, q_mvar: 0.0, closed: false}
    schedule:                  # fuse operation at 1.1 s
      - {at_s: 1.1, breaker: BRK4a, action: open}
      - {at_s: 1.1, breaker: BRK4b, action: close}
    interlocks: [[BRK4a, BRK4b]]   # the fuse moves the load: never both branches (the meter refuses it)
  - bus: 6
    branches:
      - {breaker: BRK6a, p_mw: 3.0, q_mvar: 1.7, closed: true}
      - {breaker: BRK6b, p_mw: 3.0, q_mvar: -1.2, closed: false}   # capacitive
    schedule:                  # capacitor switched on at 0.6 s
      - {at_s: 0.6, breaker: BRK6a, action: open}
      - {at_s: 0.6, breaker: BRK6b, action: close}
    interlocks: [[BRK6a, BRK6b]]
# A CPU wake-up latency limit of 0 held while the run lasts (root; docs/architecture.md, "Scheduling"): idle
# CPUs poll instead of halting, so a command does not wait for a halted (virtual) CPU to wake up. Measured on
# these VMs: inverter command latency p99 2.5-3.8 ms with it, 10-21 ms without (benchmarks/RESULTS.md).
processes:
  cpu_latency_us: 0
