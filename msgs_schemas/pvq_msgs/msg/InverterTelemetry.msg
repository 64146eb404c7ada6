# Telemetry of one PV inverter plant, published by inverter_node on /inverter/bus<N>/telemetry.
# Powers in generator convention: positive = injected into the grid; positive q_mvar = capacitive
# (the inverter supplies vars), negative = inductive (it absorbs vars).

# control_mode: what sets the inverter's reactive power now
uint8 MODE_DISPATCHED = 0      # following the dispatcher's Qcmd
uint8 MODE_HOLD_LAST = 1       # command expired: holding the last one, clipped to the capability
uint8 MODE_UNITY_PF = 2        # command expired: Q = 0
uint8 MODE_VOLT_VAR = 3        # command expired: local IEEE 1547-2018 Volt-VAR curve
uint8 MODE_FIXED_PF = 4        # command expired: fixed power factor
uint8 MODE_NO_COMMAND = 5      # no valid command received yet (Q = 0)

# link_state: the command link as this inverter sees it
uint8 LINK_OK = 0
uint8 LINK_STALE = 1           # commands older than the reversion timeout
uint8 LINK_LOST = 2            # the dispatcher's writer is not alive / deadline missed

std_msgs/Header header
uint32 sequence                # this inverter's sample count: 0 for its first sample, +1 for each one after
                               # (wraps at 2^32); the fault layer's loss and jitter draws key on it
uint32 bus                     # case-file bus number of the PCC
float64 p_mw                   # real power at the PCC
float64 q_mvar                 # reactive power at the PCC
float64 q_cmd_mvar             # reactive power command in force, after clipping to the capability
float64 s_rating_mva           # apparent-power rating
float64 q_available_mvar       # sqrt(S^2 - P^2): reactive capability left after real power
float64 v_pu                   # PCC voltage magnitude
float64 irradiance_w_m2        # plane-of-array irradiance
float64 temperature_c          # cell temperature
uint8 control_mode
float64 command_age_s          # age of the command in force; -1 when none was ever received
uint8 link_state
uint32 commands_rejected       # commands refused since start (bad authentication, stale, out of order, ...)
uint32 commands_clipped        # accepted commands outside the capability, clipped to sqrt(S^2 - P^2)
string last_rejection          # reason the last refused command was refused ('' = none refused)
float64 q_cmd_received_mvar    # the last accepted command as received, before clipping (NaN = none)
float64 command_latency_ms     # wall time from the last accepted command's publication to its reception
uint8[] auth_tag               # HMAC-SHA256 with the inverter's monitoring key over bus, sequence, header.stamp,
                               # p_mw, q_mvar, v_pu, s_rating_mva, control_mode; empty when unauthenticated
                               # (layout: docs/security.md)
