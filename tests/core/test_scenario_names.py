"""Node and link names (pvq_nodes.core.names), and the scenario side staying free of ROS imports."""

from __future__ import annotations

import subprocess
import sys

from pvq_nodes.core.names import (NODE_FEEDER_SOLVER, NODE_OPF_DISPATCHER, NODE_RECORDER, NODE_SCENARIO_CLOCK,
                                  SUBSTATION_LINK, inverter_link_name, inverter_node_bus, inverter_node_name,
                                  meter_link_name, meter_node_name)
from pvq_nodes.core.scenario import load_scenario
from pvq_nodes.ros import topics


def test_device_node_and_link_names():
    assert inverter_node_name(5) == "inverter_bus5" and meter_node_name(4) == "meter_bus4"
    assert inverter_link_name(5) == "inverter/bus5" and meter_link_name(4) == "meter/bus4"
    assert SUBSTATION_LINK == "substation"
    assert topics.inverter_node_name is inverter_node_name and topics.meter_node_name is meter_node_name


def test_inverter_node_bus_reads_back_only_inverter_node_names():
    assert inverter_node_bus(inverter_node_name(12)) == 12
    for other in ("meter_bus12", "inverter_bus", "inverter_bus12x", NODE_OPF_DISPATCHER, "xinverter_bus1"):
        assert inverter_node_bus(other) is None


def test_a_scenario_names_its_nodes_with_the_names_module():
    scenario = load_scenario("variable_load")
    assert scenario.node_names == [NODE_SCENARIO_CLOCK, NODE_FEEDER_SOLVER,
                                   *(inverter_node_name(b) for b in scenario.plant_buses),
                                   *(meter_node_name(b) for b in scenario.meter_buses),
                                   NODE_OPF_DISPATCHER, NODE_RECORDER]


def test_the_scenario_package_and_the_node_parameters_import_no_ros():
    code = ("import sys\n"
            "import pvq_nodes.core.names, pvq_nodes.core.scenario, pvq_nodes.core.scenario.generate\n"
            "import pvq_nodes.launch.node_params\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py', 'pvq_msgs')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout
