# The Bus6 load meter's telemetry does not reach the dispatcher from 0.5 s to 1.5 s: the dispatcher uses the
# case-file load of Bus6 once its input is stale, across the capacitor switching at 0.6 s.
description: meter/bus6 uplink out from 0.5 s to 1.5 s
faults:
  links:
    - link: meter/bus6
      direction: uplink
      outages: [{from_s: 0.5, to_s: 1.5}]
