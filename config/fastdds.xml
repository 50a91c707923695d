<?xml version="1.0" encoding="UTF-8" ?>
<!--
  servo_sim's Fast DDS defaults. Every servo_sim process loads this file through
  FASTRTPS_DEFAULT_PROFILES_FILE unless that variable (or FASTDDS_DEFAULT_PROFILES_FILE) is
  already set; an empty value turns it off. rmw_fastrtps applies the ROS QoS of each topic on
  top, so only what ROS does not set comes from here.

  Reliable writers piggyback no heartbeat on their data (Fast DDS's default does, and readers
  answer heartbeats with acknowledgements); they send one every 100 ms instead, so a lost
  sample is repaired within 100 ms. Measured here with servo_benchmark, with this file and
  with FASTRTPS_DEFAULT_PROFILES_FILE= (empty): see the README's Speed section.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="servo_sim_writer" is_default_profile="true">
    <qos>
      <disable_heartbeat_piggyback>true</disable_heartbeat_piggyback>
    </qos>
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
