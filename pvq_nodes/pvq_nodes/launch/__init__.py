"""Launching a pvq run without ``ros2 launch``: the run plan, process supervision and faults, the run itself.

Each module is imported by its own name; nothing is re-exported here, and nothing ROS is imported at import
time (the graph watcher imports rclpy in its child process).
"""
