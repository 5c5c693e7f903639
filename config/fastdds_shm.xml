<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile for `bladevib graph --processes` (one process per node).
     With the default transports, 1280x720 mono8 images at 60 Hz between two
     processes arrived only 71-76 %; a shared-memory transport with a 16 MB
     segment and 4 MB maximum message delivered 100 % (notes/platform-facts.md).
     UDPv4 stays for discovery and for peers on other hosts; the built-in
     transports are off so that only these two are used. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>bladevib_shm</transport_id>
        <type>SHM</type>
        <segment_size>16777216</segment_size>
        <maxMessageSize>4194304</maxMessageSize>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>bladevib_udp</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="bladevib_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>bladevib_shm</transport_id>
          <transport_id>bladevib_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
