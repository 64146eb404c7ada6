# Lock-step pacing (docs/lockstep.md): the scenario clock grants one phase of one step on /physics/step.
# Every stepped node does the work of that phase at that sim time, waits until its readers have acknowledged
# what it published and answers with a StepAck. A SETTLE grant (before t = 0) asks every member to report its
# DDS matches, until the graph is complete.

uint8 PHASE_DEVICES = 0        # plants and meters: take commands and the last grid state, step, publish
uint8 PHASE_GRID = 1           # the feeder solves the step's injections; the dispatcher acts at its ticks
uint8 PHASE_SETTLE = 255       # before the start: report the matched endpoints (StepAck.report)

int64 step                     # 0, 1, 2, ... (the k-th granted sim time); -1 while settling
builtin_interfaces/Time time   # the sim time of the step
uint8 phase
bool last                      # the final step: the run ends after it
