<?xml version="1.0" encoding="UTF-8"?>
<!--
  flexarm: loopback-only Fast DDS profile (Fast DDS 2.14, ROS 2 Jazzy).

  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST alone stops multicast discovery, but
  Fast DDS still opens UDP sockets on 0.0.0.0 and on every NIC. This profile
  replaces the built-in transports by:
    * a UDPv4 transport whitelisted to 127.0.0.1 (discovery + cross-process data),
    * a shared-memory transport (fast same-host data path).
  Selected by FASTRTPS_DEFAULT_PROFILES_FILE (scripts/env.sh sets it); the
  participant profile below is the default one, so every node picks it up.
  tests/test_dds_loopback.py proves that every UDP socket stays on 127.0.0.1.

  Fast DDS's own warnings and errors go to stderr (its default consumer writes
  them to stdout, into the output of `flexarm topic echo` and `param get`).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <log>
    <use_default>FALSE</use_default>
    <consumer>
      <class>StdoutErrConsumer</class>
      <property>
        <name>stderr_threshold</name>
        <value>Log::Kind::Info</value>
      </property>
    </consumer>
  </log>
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>flexarm_udpv4_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <!-- initial-peer port probing reaches 32 participants per host and domain
             (Fast DDS default 4; a sim_full graph runs ~8 processes) -->
        <maxInitialPeersRange>32</maxInitialPeersRange>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>flexarm_shm</transport_id>
        <type>SHM</type>
        <!-- A reader process descheduled for tens of ms on two loaded cores must not lose the
             1 kHz streams: each participant's segment holds 4 MB of samples (default 512 KB) and
             its listening port 4096 of them (default 512, about 0.1 s of the graph's traffic). -->
        <segment_size>4194304</segment_size>
        <port_queue_capacity>4096</port_queue_capacity>
      </transport_descriptor>
    </transport_descriptors>

    <participant profile_name="flexarm_localhost_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>flexarm_udpv4_loopback</transport_id>
          <transport_id>flexarm_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
