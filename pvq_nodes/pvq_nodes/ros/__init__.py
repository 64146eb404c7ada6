"""ROS-side helpers shared by the nodes and tools: topic names, QoS profiles, node entry points."""
