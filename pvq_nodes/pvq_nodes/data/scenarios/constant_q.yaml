# Thesis section 5.1, "Test Case - Constant Reactive Power Output" (figures 5.1-5.3).
#
# A constant reactive-power command of zero (unity power factor) to both inverters: the dispatcher is
# disabled, so it sends Qcmd = 0 every period instead of solving the OPF. The Bus3 array gets full sun,
# the Bus5 array a minimal irradiance. Loads stay at the case file's values (table 4.1).
#
# What to expect (reduced plant model, p_rated_mw = 0.9 * 0.5 MVA = 0.45 MW at 1000 W/m2):
#   * Bus3: P3 settles near 0.45 MW, "nearly equal to the inverter rating" (figure 5.1); Q3 stays ~0.
#   * Bus5: P5 ~ 0.45 * 20/1000 = 0.009 MW, "essentially zero" (figure 5.2); Q5 stays ~0 (figure 5.3).
#   * The substation supplies the rest of the 11 MW + j4.4 Mvar feeder load plus the line losses.
name: constant_q
description: >-
  Thesis 5.1: Qcmd = 0 to both inverters (no OPF), Bus3 at 1000 W/m2, Bus5 at 20 W/m2, case-file loads.
network: thesis
duration_s: 2.0
real_time_factor: 0.5          # sim seconds per wall second (slow machines); `pvq run --rtf` overrides
clock_step_s: 0.005
telemetry_period_s: 0.02
solver_period_s: 0.02
dispatch:
  enabled: false               # no-support baseline: Qcmd 0 to every inverter
  period_s: 0.25
  monitored_loads: [4, 6]
plants:
  - bus: 3
    s_rating_mva: 0.5
    irradiance_w_m2: 1000      # high irradiance, full sun
    temperature_c: 25
  - bus: 5
    s_rating_mva: 0.5
    irradiance_w_m2: 20        # minimal irradiance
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
