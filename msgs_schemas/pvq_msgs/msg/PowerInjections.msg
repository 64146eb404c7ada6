# The physical injections of a node process' devices, on /physics/injections (physics plane, docs/planes.md).
# Every process with devices writes this one topic. Lock-step: one message per process and step, with an entry
# for every device that stepped in it. Real time: one message per device step, with that device's entry.

std_msgs/Header header         # stamp: sim time of the step; frame_id: the process' physics-plane node
PowerInjection[] inverters     # the plants' injections (generator convention)
PowerInjection[] loads         # the meters' draws (load convention)
