<?xml version="1.0" encoding="UTF-8" ?>
<!-- trackagent node / play, discovery "localhost": Fast DDS (rmw_fastrtps_cpp) with shared-memory
     segments of 32 MB. Fast DDS's default segment is 512 kB, so a 640x480 16-bit depth image
     (600 kB) falls back to UDP fragments, and a best-effort (sensor-data) subscriber lost most of
     them here (7 of 150 frames arrived at 30 Hz; all 150 with this profile). Used unless
     FASTDDS_DEFAULT_PROFILES_FILE is set. Fast DDS XML reference:
     https://fast-dds.docs.eprosima.com/en/latest/fastdds/xml_configuration/transports.html -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>trackagent_shm</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
        <maxMessageSize>8388608</maxMessageSize>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>trackagent_udp</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="trackagent_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>trackagent_shm</transport_id>
          <transport_id>trackagent_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
