# The dispatcher process is killed (SIGKILL) at 0.9 s and restarted 0.3 s later: the inverters keep the last
# command until it is stale, and accept the restarted dispatcher's commands (sequence 1, newer issue time).
# The restarted process needs about 0.55 s of sim time at variable_load's rtf 0.5 to start (~1.1 s wall:
# imports, OPF build) and first dispatches at 1.75 s, and DDS can take longer still to match it with every
# inverter and meter on a loaded host (in a 2 s run one inverter was still unmatched at 2.0 s and the run showed
# no recovery): the preset asks for 3 s, and the experiment runs every variant that long.
description: opf_dispatcher killed at 0.9 s, restarted 0.3 s later (runs last at least 3 s)
min_duration_s: 3.0
faults:
  events:
    - {at_s: 0.9, kill: opf_dispatcher, signal: KILL, restart_after_s: 0.3}
