"""Topic and service names of the pvq graph, in one place (see docs/architecture.md).

Node and link names are in :mod:`pvq_nodes.core.names`; the two node-name helpers are re-exported here.
"""

from pvq_nodes.core.names import inverter_node_name, meter_node_name  # noqa: F401  (re-exported)

CLOCK = "/clock"
SCENARIO_PROGRESS = "/scenario/progress"
GRID_STATE = "/grid/state"
SUBSTATION_SETPOINT = "/substation/v_setpoint"
DISPATCHER_STATUS = "/dispatcher/status"
FAULTS_LINK_STATE = "/faults/link_state"


def inverter_telemetry(bus: int) -> str:
    return f"/inverter/bus{int(bus)}/telemetry"


def inverter_command(bus: int) -> str:
    return f"/inverter/bus{int(bus)}/q_cmd"


def meter_telemetry(bus: int) -> str:
    return f"/meter/bus{int(bus)}/telemetry"


def breaker_service(bus: int) -> str:
    return f"/meter/bus{int(bus)}/operate_breaker"

