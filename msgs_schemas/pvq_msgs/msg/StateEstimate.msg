# The state estimator's estimate of the feeder, on /estimator/state (one per dispatch tick it estimates for).
# Loads in load convention; voltages in pu, angles in degrees (slack = its case-file angle).

std_msgs/Header header         # stamp: the sim time the estimate is for
uint64 estimate_id             # 1 for the first estimate, +1 for each one after
bool success                   # false: no estimate this time (see status); the arrays are empty
string status                  # ok, or why not (unobservable, not converged, no inputs yet)
uint32 iterations              # Gauss-Newton iterations
float64 solve_ms               # wall time of the estimate
float64 objective              # weighted sum of squared residuals of the measurements kept
uint32 measurements            # measurements used (pseudo and virtual ones included)
uint32[] bus                   # every bus, case-file order
float64[] v_pu                 # estimated voltage magnitude
float64[] v_sigma_pu           # its standard deviation
float64[] angle_deg
uint32[] load_bus              # every bus with a load (metered or not)
float64[] load_p_mw            # estimated load
float64[] load_q_mvar
float64[] load_p_sigma_mw      # standard deviation of each estimated load (NaN: estimation.uncertainty false)
float64[] load_q_sigma_mvar
bool[] load_pseudo             # true: no fresh meter sample, its pseudo-measurement stood in
string[] dropped               # measurements dropped as bad data (largest normalised residual), e.g. p@meter/bus4
float64 max_normalised_residual   # of the measurements kept (NaN: not computed)
