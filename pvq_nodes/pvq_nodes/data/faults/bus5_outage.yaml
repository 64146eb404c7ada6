# The SCADA link of the Bus5 inverter is cut in both directions from 0.6 s to 1.4 s of the variable_load case:
# the dispatches at 0.75, 1.0 and 1.25 s get no Bus5 telemetry and report its link LINK_LOST (nothing delivered
# within telemetry_deadline_s). The outage (0.8 s) is shorter than variable_load's staleness limit (1 s), so Bus5
# never becomes stale: the OPF keeps using its last sample and commands it as available, and those commands are
# dropped. Bus5 reverts to its fallback after reversion_timeout_s and reports LINK_LOST itself (no command
# delivered within command_deadline_s); the Bus6 capacitor (0.6 s) and the Bus4 fuse (1.1 s) both happen during
# the outage. The first dispatch after it (1.5 s) has Bus5 back.
description: inverter/bus5 uplink and downlink out from 0.6 s to 1.4 s
faults:
  links:
    - link: inverter/bus5
      direction: both
      outages: [{from_s: 0.6, to_s: 1.4}]
