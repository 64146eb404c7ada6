"""The numerical core: feeder data, power flow, OPF and device models. Imports no rclpy."""
