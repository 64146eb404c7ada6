cmake_minimum_required(VERSION 3.16)
project(pvq_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/InverterTelemetry.msg"
  "msg/LoadMeterTelemetry.msg"
  "msg/ReactivePowerCommand.msg"
  "msg/VoltageSetpoint.msg"
  "msg/FeederState.msg"
  "msg/DispatcherStatus.msg"
  "msg/LinkState.msg"
  "msg/PowerInjection.msg"
  "msg/PowerInjections.msg"
  "msg/StepGrant.msg"
  "msg/StepAck.msg"
  "msg/SecurityEvent.msg"
  "msg/TimeBeacon.msg"
  "msg/VoltVarCurve.msg"
  "msg/StateEstimate.msg"
  "msg/AgentExchange.msg"
  "srv/OperateBreaker.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
