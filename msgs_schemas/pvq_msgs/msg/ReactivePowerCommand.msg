# Reactive power command (Qcmd) from the dispatcher to one inverter, on /inverter/bus<N>/q_cmd.
# Generator convention: positive q_mvar asks the inverter to supply vars (capacitive).

std_msgs/Header header         # stamp: when the message was published
uint32 target_bus              # case-file bus number of the inverter this command is for
float64 q_mvar                 # commanded reactive power at the PCC
uint64 sequence                # increases by one with every dispatch; receivers refuse repeats
builtin_interfaces/Time issue_time   # ROS time at which the dispatcher issued the command
float64 valid_for_s            # the command expires issue_time + valid_for_s (0 = no expiry)
uint64 dispatch_id             # the dispatch that produced it (matches DispatcherStatus.dispatch_id)
uint8[] auth_tag               # HMAC-SHA256 over the fields above; empty when unauthenticated
