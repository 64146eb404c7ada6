# Telemetry of one load meter, published by load_meter_node on /meter/bus<N>/telemetry.
# Load convention: p_mw and q_mvar are drawn from the grid; positive q_mvar = inductive, negative = capacitive.

std_msgs/Header header
uint32 sequence                # this meter's sample count: 0 for its first sample, +1 for each one after
                               # (periodic or on a breaker change; wraps at 2^32); fault draws key on it
uint32 bus                     # case-file bus number
float64 p_mw                   # real power drawn by the closed load branches
float64 q_mvar                 # reactive power drawn by the closed load branches
float64 v_pu                   # bus voltage magnitude
string[] breaker_names         # e.g. BRK6a, BRK6b
bool[] breaker_closed          # state of each breaker, same order as breaker_names
uint8[] auth_tag               # HMAC-SHA256 with the meter's monitoring key over bus, sequence, header.stamp,
                               # p_mw, q_mvar; empty when unauthenticated (layout: docs/security.md)
