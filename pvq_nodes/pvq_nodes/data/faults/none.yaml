# No communication faults: the reference run of a comm-loss experiment.
description: no faults (reference)
faults: {}
