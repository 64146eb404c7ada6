# 30 % random loss on every SCADA link (inverter telemetry and commands, meter telemetry) for the whole run.
# The drop decision is a function of the seed, the link, the direction and the message sequence number:
# reproducible.
description: 30 % random loss on every inverter and meter link, seed 1
faults:
  seed: 1
  links:
    - {link: all, direction: both, loss_pct: 30}
