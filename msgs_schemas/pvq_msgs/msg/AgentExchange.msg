# One round's message of a distributed-controller agent to its peers, on /agent/bus<N>/exchange
# (dispatch.mode distributed; docs/controllers.md, "The distributed controller"): the net reactive withdrawal
# of each bus of its area (loads minus shunt, its own plant at the Q it is trying) and the net real withdrawal
# (loads minus its plant's P), for one dispatch and round. Round `rounds` (the last) carries the plant's command;
# the substation's agent sets the substation voltage from those.

std_msgs/Header header   # stamp = the dispatch's sim time
uint32 bus               # the sending agent's plant bus
uint64 dispatch_id       # +1 per dispatch of this agent, from 1
uint32 round             # 0 .. rounds-1 within the dispatch
uint32 sequence          # +1 per message of this agent, from 1 (the fault layer's draws)
uint32[] area_bus        # the buses of the agent's area
float64[] net_q_mvar     # their net reactive withdrawal (same order), Mvar
float64[] net_p_mw       # their net real withdrawal (same order), MW
float64 q_mvar           # the agent's plant at the end of the round before this one, Mvar (generator)
float64 compute_ms       # the agent's compute in this dispatch so far, ms
uint8[] auth_tag         # HMAC-SHA256 (32 bytes) with the sending plant's session key; empty when unsigned
