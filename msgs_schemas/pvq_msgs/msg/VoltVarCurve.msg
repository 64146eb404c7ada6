# A Volt-VAR curve set centrally for one inverter's local control, on /inverter/bus<N>/volt_var_curve
# (dispatch plug-ins that send curves, e.g. pvq_nodes.core.controllers.volt_var_opt). The inverter applies it
# when its fallback is volt_var: once commands go stale it keeps regulating on its own PCC voltage.
std_msgs/Header header         # stamp: when the message was published
uint32 target_bus              # case-file bus number of the inverter this curve is for
uint64 sequence                # increases with every curve sent; receivers refuse repeats and older ones
builtin_interfaces/Time issue_time   # ROS time at which the dispatcher issued it
uint64 dispatch_id             # the dispatch that produced it
float64[] v_pu                 # V1..V4, increasing (pu)
float64[] q_pct                # Q1..Q4 in percent of the inverter's S rating, positive = injection
uint8[] auth_tag               # HMAC-SHA256 over the fields above with the inverter's key; empty when unauthenticated
