# The physical coupling of one device into the feeder: physics plane, not SCADA (docs/planes.md). An entry of
# pvq_msgs/PowerInjections: an inverter's in its `inverters` (generator convention: p_mw, q_mvar delivered into
# the grid, positive q_mvar = capacitive injection), a load meter's in its `loads` (load convention: p_mw,
# q_mvar drawn from the grid, positive q_mvar = inductive), once per model step. The feeder solver takes its
# injections from these; no communication fault touches them.

std_msgs/Header header         # stamp: sim time of the step; frame_id: the device's node
uint32 sequence                # this device's step count: 0 for its first step, +1 for each one after
uint32 bus                     # case-file bus number
float64 p_mw
float64 q_mvar
