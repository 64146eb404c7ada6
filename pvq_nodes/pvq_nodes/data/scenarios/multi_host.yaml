# The parts on different machines (issue 7): thesis 5.3 "Variable Load" (as variable_load.yaml) with the OPF
# dispatcher and each of the two inverters on a test host of its own -- a Linux network namespace joined to the
# others by a veth link and a bridge (pvq_nodes.launch.netns, docs/multi-host.md) -- so that commands and
# telemetry cross a real network stack (DDS over UDPv4). The recorder, clock, feeder solver and meters stay on
# the launcher's machine (the root namespace). No link is cut: the dispatches are those of variable_load.
#
# Needs root, `ip` and `nft` (launch_scripts/setup.sh installs them); `pvq run` refuses it otherwise.
name: multi_host
description: >-
  Thesis 5.3 (variable_load) with the OPF dispatcher and both inverters each on a host of their own (network
  namespaces over a bridge, DDS over UDPv4); needs root.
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
  - bus: 6
    branches:
      - {breaker: BRK6a, p_mw: 3.0, q_mvar: 1.7, closed: true}
      - {breaker: BRK6b, p_mw: 3.0, q_mvar: -1.2, closed: false}   # capacitive
    schedule:                  # capacitor switched on at 0.6 s
      - {at_s: 0.6, breaker: BRK6a, action: open}
      - {at_s: 0.6, breaker: BRK6b, action: close}
faults:
  network:
    hosts: [opf_dispatcher, inverter_bus3, inverter_bus5]
