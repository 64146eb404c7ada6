# State of one emulated SCADA link, published on /faults/link_state by the node that receives over it
# (its application-layer fault layer) whenever the state changes and once per second of sim time.
# A link joins a field device and the dispatcher; uplink = telemetry device -> dispatcher,
# downlink = commands dispatcher -> device.

uint8 STATE_UP = 0             # no impairment in force
uint8 STATE_DOWN = 1           # inside an outage window: every message dropped
uint8 STATE_DEGRADED = 2       # random loss and/or added latency in force

std_msgs/Header header         # stamp: sim time of the report; frame_id: the receiving node
string link                    # inverter/bus<N>, meter/bus<N> or substation
string direction               # uplink | downlink
uint8 state
float64 loss_pct               # random loss in force, percent
float64 latency_s              # added delay in force
float64 jitter_s               # added uniform jitter bound in force
uint64 delivered               # messages handed to the node since start
uint64 dropped                 # messages dropped by the fault layer since start (outage + loss)
