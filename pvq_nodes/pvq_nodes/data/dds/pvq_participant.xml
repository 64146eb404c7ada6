<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS participant profile of every pvq process (pvq_nodes.ros.dds_profile).

  fastdds.type_propagation = disabled: no type objects in discovery and no TypeLookup service. Every pvq
  process has the type support of every pvq message built in, so endpoints match on topic and type name, as
  in ROS 2 before XTypes. With propagation on (Fast DDS 3.2's default) each participant asks its peers for
  every type it has not registered itself, and the thread that handles the replies (dds.tls.replies) died
  with a general protection fault in libfastdds 3.2 twice in a day of runs here, taking its process with it:
  a meter in CI, a node of a 20-process benchmark (docs/architecture.md, "DDS profile").

  A profile of your own (FASTDDS_DEFAULT_PROFILES_FILE set before pvq starts) replaces this one: give it the
  same property.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="pvq_participant" is_default_profile="true">
      <rtps>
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
  </profiles>
</dds>
