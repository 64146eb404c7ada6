# The dispatcher process is killed (SIGKILL) at 0.9 s and restarted 0.3 s later: the inverters keep the last
# command until it is stale, and accept the restarted dispatcher's commands (sequence 1, newer issue time).
description: opf_dispatcher killed at 0.9 s, restarted 0.3 s later
faults:
  events:
    - {at_s: 0.9, kill: opf_dispatcher, signal: KILL, restart_after_s: 0.3}
