"""Topic and service names of the pvq graph, in one place (see docs/architecture.md).

Node and link names are in :mod:`pvq_nodes.core.names`; the two node-name helpers are re-exported here.
"""

from pvq_nodes.core.names import inverter_node_name, meter_node_name  # noqa: F401  (re-exported)

CLOCK = "/clock"
SCENARIO_PROGRESS = "/scenario/progress"
GRID_STATE = "/grid/state"
SUBSTATION_SETPOINT = "/substation/v_setpoint"
DISPATCHER_STATUS = "/dispatcher/status"
ESTIMATOR_STATE = "/estimator/state"
FAULTS_LINK_STATE = "/faults/link_state"
SECURITY_EVENTS = "/security/events"
# the physics plane (docs/planes.md); /clock and /grid/state are there too, mirrored on the SCADA domain
PHYSICS_STEP = "/physics/step"
PHYSICS_STEP_ACK = "/physics/step_ack"
#: the clock's authenticated sim time (pvq_msgs/TimeBeacon), beside /clock (docs/security.md, "Time beacon")
TIME_BEACON = "/physics/time_beacon"
#: topics that exist on the physics plane (a recorder takes them from there)
PHYSICS_TOPICS = (CLOCK, GRID_STATE)
PHYSICS_PREFIX = "/physics/"


#: every device's physical injection (``pvq_msgs/PowerInjections``, one writer per device process)
PHYSICS_INJECTIONS = "/physics/injections"


def on_physics_plane(topic: str) -> bool:
    """Whether ``topic`` travels on the physics plane."""
    return topic in PHYSICS_TOPICS or topic.startswith(PHYSICS_PREFIX)


def inverter_telemetry(bus: int) -> str:
    return f"/inverter/bus{int(bus)}/telemetry"


def inverter_command(bus: int) -> str:
    return f"/inverter/bus{int(bus)}/q_cmd"


def inverter_volt_var_curve(bus: int) -> str:
    return f"/inverter/bus{int(bus)}/volt_var_curve"


def agent_exchange(bus: int) -> str:
    """The distributed controller's agent messages of the plant at ``bus`` (``pvq_msgs/AgentExchange``)."""
    return f"/agent/bus{int(bus)}/exchange"


def meter_telemetry(bus: int) -> str:
    return f"/meter/bus{int(bus)}/telemetry"


def breaker_service(bus: int) -> str:
    return f"/meter/bus{int(bus)}/operate_breaker"

