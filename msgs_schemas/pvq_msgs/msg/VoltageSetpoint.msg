# Substation voltage setpoint from the dispatcher to the substation regulator, on /substation/v_setpoint.

std_msgs/Header header
float64 v_pu                   # voltage magnitude setpoint at the slack bus
uint64 sequence
builtin_interfaces/Time issue_time
float64 valid_for_s
uint64 dispatch_id
uint8[] auth_tag
