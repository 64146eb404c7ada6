"""Scenario files: one YAML file describes a whole run (network, timing, plants, loads, dispatch, fallbacks,
faults, processes, security); :func:`load_scenario` reads and validates it into a :class:`Scenario` before
anything starts, and every problem is a :class:`ScenarioError` naming the file, the field path and the line.

The format is that of docs/architecture.md ("Scenario files"); the package layout and the YAML dialect are in
docs/scenario.md. Generation from a case is :mod:`.generate`; the node parameters of a run are
:mod:`pvq_nodes.launch.node_params`. This package imports no ROS code.
"""

from .errors import ScenarioError
from .files import shipped_fault_presets, shipped_scenarios
from .model import (CPU_LATENCY_MAX_US, PACES, SECURITY_MODES, DispatchMode, DispatchSpec, LoadSpec, Pace, PlantModel,
                    PlantSpec, ProcessLayout, Scenario, SecuritySpec, run_node_names)
from .presets import fault_preset_description, fault_preset_min_duration_s, load_fault_preset
from .reader import load_scenario
from .summary import scenario_summary_text

__all__ = [
    "CPU_LATENCY_MAX_US",
    "DispatchMode",
    "DispatchSpec",
    "LoadSpec",
    "PACES",
    "Pace",
    "PlantModel",
    "PlantSpec",
    "ProcessLayout",
    "SECURITY_MODES",
    "Scenario",
    "ScenarioError",
    "SecuritySpec",
    "fault_preset_description",
    "fault_preset_min_duration_s",
    "load_fault_preset",
    "load_scenario",
    "run_node_names",
    "scenario_summary_text",
    "shipped_fault_presets",
    "shipped_scenarios",
]
