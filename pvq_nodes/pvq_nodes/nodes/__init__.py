"""The pvq ROS 2 nodes: one node per module, each with ``main(args=None)`` (see docs/architecture.md)."""
