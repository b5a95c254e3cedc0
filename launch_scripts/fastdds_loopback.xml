<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for FLORA-ROS on one machine: shared memory with a 16 MiB segment (the
     default 512 KB loses most 640x480 frames, see NOTES.md) and UDP only on 127.0.0.1, so no
     traffic leaves loopback. Loaded through FASTRTPS_DEFAULT_PROFILES_FILE by the launcher and tests. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>flora_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>flora_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="flora_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>flora_shm</transport_id>
        <transport_id>flora_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
