"""pvq: a ROS 2 emulation of a distribution-grid SCADA system with an OPF reactive-power dispatcher."""

__version__ = "0.1.0"
