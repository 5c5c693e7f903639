<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile for `bladevib graph` with processes (one process per node).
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
        <builtin>
          <discovery_config>
            <!-- Announce for 3 s instead of 0.5 s after start: a participant that started
                 a little earlier (the graph's monitor, a node that imports faster) would
                 otherwise see this one only at the next periodic announcement, 3 s later. -->
            <initialAnnouncements>
              <count>30</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
        <userTransports>
          <transport_id>bladevib_shm</transport_id>
          <transport_id>bladevib_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
