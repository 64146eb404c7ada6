# The Bus6 load meter's telemetry does not reach the dispatcher from 0.5 s to 1.5 s: the dispatches at 0.75, 1.0
# and 1.25 s report meter/bus6 LINK_LOST (nothing delivered within telemetry_deadline_s) and use its last
# measured load, the heavy inductive one from before the capacitor switched at 0.6 s. The outage (1 s) is not
# longer than variable_load's staleness limit (1 s), so the input is not stale before 1.5 s; at 1.5 s it is just
# past it (1.02 s old in the run of 2026-12-21) and the case-file load stands in at that one dispatch. The cost
# of the outage is mostly that of a wrong (old) load. A state estimator (estimation.mode: wls) calls the meter
# lost once it has been silent for the telemetry deadline (0.1 s) and puts its pseudo-measurement in its place
# (estimation.lost_meter: pseudo), or holds its last sample (hold).
description: meter/bus6 uplink out from 0.5 s to 1.5 s
faults:
  links:
    - link: meter/bus6
      direction: uplink
      outages: [{from_s: 0.5, to_s: 1.5}]
