# Status of one dispatch of the OPF dispatcher, on /dispatcher/status.

uint8 ALARM_NONE = 0
uint8 ALARM_OPF_FAILED = 1         # the OPF failed: the last feasible commands are held
uint8 ALARM_INPUTS_MISSING = 2     # some inputs were stale or absent: see missing_inputs
uint8 ALARM_BAD_INPUT = 3          # some telemetry was rejected (NaN, inf, negative rating, ...)

# link states of the inputs as the dispatcher sees them (the values of InverterTelemetry.LINK_*)
uint8 LINK_OK = 0
uint8 LINK_STALE = 1               # last sample older than the staleness limit: treated as unavailable
uint8 LINK_LOST = 2                # deadline missed or the device's writer not alive

std_msgs/Header header
uint64 dispatch_id
bool enabled                   # false: no-support baseline, commands are 0
string solver_status           # IPOPT return status, e.g. Solve_Succeeded
bool success
uint32 iterations
float64 solve_ms               # wall time of the OPF solve
float64 cycle_ms               # wall time from the dispatch tick to the last command published
float64 objective_losses_kw    # optimal active losses
float64 v_substation_pu        # substation voltage setpoint issued
uint32[] opf_bus               # every bus of the feeder, with the voltage the OPF found there (parallel arrays;
float64[] opf_v_pu             #   empty when this dispatch has no OPF solution: disabled, failed, plug-in)
uint32[] inverter_bus
float64[] inverter_p_mw        # the PV real power used as input
float64[] inverter_input_age_s # age of each PV input (-1 = none, the case file value was used)
uint8[] inverter_link_state   # LINK_* of each plant's telemetry link
bool[] inverter_available     # false: the OPF held this plant's Q at what its fallback implies
float64[] q_cmd_mvar           # command issued to each inverter
uint32[] load_bus              # monitored load buses
float64[] load_p_mw            # load real power used as input
float64[] load_q_mvar
float64[] load_input_age_s
uint8[] load_link_state       # LINK_* of each monitored load's telemetry link
string[] missing_inputs        # never received, e.g. inverter/bus5, meter/bus4 (case-file values used)
string[] unavailable_inputs    # older than the staleness limit (device treated as unavailable)
uint64 estimate_id             # the state estimate whose loads were used, every load bus (0: none; telemetry)
uint8 alarm
string alarm_text
# telemetry samples refused since start, one entry per input and kind (parallel arrays): kind is one of
# unauthenticated, forged (tag missing or not verifying), future (stamped ahead of the dispatcher's time),
# out_of_order (older than the stored sample: reordered or replayed), invalid (non-finite, bad mode or rating)
string[] refusal_input
string[] refusal_kind
uint32[] refusal_count
