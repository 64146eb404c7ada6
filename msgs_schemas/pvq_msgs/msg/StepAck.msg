# Lock-step pacing (docs/lockstep.md): a stepped process answers each StepGrant of a phase it works in, on
# /physics/step_ack, once its readers have acknowledged what it published in that phase.

string member                  # the answering process (its physics-plane node)
string[] nodes                 # the stepped ROS nodes it covers (a grouped process covers several)
uint8[] phases                 # the phases it works in (StepGrant.PHASE_*)
int64 step                     # the StepGrant.step answered (-1: a settle report)
uint8 phase                    # the StepGrant.phase answered
int64 next_due_ns              # the earliest sim time at which it has work next, ns (-1 = none)
string report                  # settle reports only: JSON of the matched endpoints (docs/lockstep.md)
