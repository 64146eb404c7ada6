# The SCADA link of the Bus5 inverter is cut in both directions from 0.6 s to 1.4 s of the variable_load case:
# the dispatches at 0.75, 1.0 and 1.25 s see no Bus5 telemetry (stale after staleness_limit_s) and Bus5 gets no
# commands, so it reverts to its fallback after reversion_timeout_s; the Bus6 capacitor (0.6 s) and the Bus4
# fuse (1.1 s) both happen during the outage.
description: inverter/bus5 uplink and downlink out from 0.6 s to 1.4 s
faults:
  links:
    - link: inverter/bus5
      direction: both
      outages: [{from_s: 0.6, to_s: 1.4}]
