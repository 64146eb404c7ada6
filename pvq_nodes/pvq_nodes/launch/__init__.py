"""Launching a pvq run without ``ros2 launch``: process supervision (:mod:`.supervisor`, ROS-free) and one
scenario run (:mod:`.runner`: params file, the process set in order, waiting for the end, the summary).

Nothing ROS is imported here; :mod:`.runner` imports rclpy only when a run starts.
"""

from . import supervisor as _supervisor
from .supervisor import *  # noqa: F401,F403  (the names in supervisor.__all__)

__all__ = list(_supervisor.__all__)
