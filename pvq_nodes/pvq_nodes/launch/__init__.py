"""Launching a pvq run without ``ros2 launch``: process supervision (:mod:`.supervisor`, ROS-free) and one
scenario run (:mod:`.runner`: params file, the process set in order, waiting for the end, the summary).

Nothing ROS is imported here; :mod:`.runner` imports rclpy only when a run starts.
"""

from .supervisor import (ManagedProcess, ProcessDied, ProcessSpec, ProcessStartError, StartupTimeout,
                         StopRequested, Supervisor, SupervisorError, default_domain_id, describe_returncode,
                         launch_environment)

__all__ = [
    "ManagedProcess",
    "ProcessDied",
    "ProcessSpec",
    "ProcessStartError",
    "StartupTimeout",
    "StopRequested",
    "Supervisor",
    "SupervisorError",
    "default_domain_id",
    "describe_returncode",
    "launch_environment",
]
