<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of every process of a lock-step run (pvq_nodes.process.contract.LOCKSTEP_PROFILE_PATH):
  pvq_participant.xml's participant, plus the writer and reader timing lock-step pacing needs.

  fastdds.type_propagation = disabled: no type objects in discovery and no TypeLookup service. Every pvq
  process has the type support of every pvq message built in, so endpoints match on topic and type name, as
  in ROS 2 before XTypes. With propagation on (Fast DDS 3.2's default) each participant asks its peers for
  every type it has not registered itself, and the thread that handles the replies (dds.tls.replies) died
  with a general protection fault in libfastdds 3.2 twice in a day of runs here, taking its process with it:
  a meter in CI, a node of a 20-process benchmark (docs/architecture.md, "DDS profile").

  Discovery: a participant announces itself 10 times 50 ms apart when it starts and then every 0.5 s
  (Fast DDS's defaults: 5 times 100 ms, then every 3 s), and peers drop it after 10 s of silence (default 20 s).
  A process that misses a new peer's first announcements (stalled on a busy host) otherwise matches it only
  at the next periodic one: in a comm-loss experiment a restarted dispatcher never heard one inverter's
  telemetry in the 1.75 s of sim time (3.5 s wall) left after the restart, while the recorder did.

  Writers and readers (lock-step pacing, docs/lockstep.md): a reliable writer with unacknowledged samples sends
  a heartbeat every 1 ms (default 3 s) and a reader answers one at once (default 5 ms), so that a writer's
  wait for the acknowledgement of what it published (rclpy's wait_for_all_acked) takes about a millisecond
  instead of seconds. A writer whose samples are all acknowledged sends no periodic heartbeats. The launcher
  gives each lock-step run a copy with a period for its size, 1 to 20 ms (process/contract.py).

  A profile of your own (FASTDDS_DEFAULT_PROFILES_FILE set before pvq starts) replaces this one: give it the
  same property.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="pvq_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
            <initialAnnouncements>
              <count>10</count>
              <period><sec>0</sec><nanosec>50000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
        <propertiesPolicy>
          <properties>
            <property>
              <name>fastdds.type_propagation</name>
              <value>disabled</value>
            </property>
          </properties>
        </propertiesPolicy>
      </rtps>
    </participant>
    <data_writer profile_name="pvq_writer" is_default_profile="true">
      <times><heartbeat_period><sec>0</sec><nanosec>1000000</nanosec></heartbeat_period></times>
    </data_writer>
    <data_reader profile_name="pvq_reader" is_default_profile="true">
      <times><heartbeat_response_delay><sec>0</sec><nanosec>0</nanosec></heartbeat_response_delay></times>
    </data_reader>
  </profiles>
</dds>
