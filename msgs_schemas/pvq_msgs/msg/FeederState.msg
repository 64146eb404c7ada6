# The physical state of the feeder, published by feeder_solver_node on /grid/state after every power flow.
# Substation powers in generator convention (positive = delivered by the utility into the feeder).

std_msgs/Header header
bool converged                 # false: the power flow failed; voltages repeat the last good solution
uint32 iterations
float64 solve_ms
uint32[] bus                   # case-file bus numbers, in case-file order
float64[] v_pu                 # voltage magnitude of each bus
float64[] angle_deg            # voltage angle of each bus, slack = 0
float64[] p_injection_mw       # net injection of each bus (generation - load)
float64[] q_injection_mvar
float64 v_substation_pu
float64 p_substation_mw
float64 q_substation_mvar
float64 losses_kw              # active losses of the feeder
float64 losses_kvar
uint32 setpoints_rejected      # substation setpoints refused so far (forged, expired, from the future, replayed, ...)
string last_rejection          # the reason of the latest refusal ("" = none yet)
