<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The package's Fast DDS profile: every participant of its nodes on UDPv4 over the
  loopback interface only, without the shared-memory transport.

  Why: with shared memory, Fast DDS 2.14 checks the port of a newly matched peer on the
  same host, and when that port was left by a process that died (a `ros2 topic echo`
  ended by kill -9, Ctrl-C mid-discovery) the check waits for its timeout while holding
  a lock the node's publish needs: the control loop's torque stops for up to a second
  (docs/reliability.md). Over UDP a dead peer costs a send to a closed port, nothing more.

  It confines the participant to this machine as ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
  does (sockets on 127.0.0.1 only, discovery by unicast to 127.0.0.1, no multicast), and
  it must be loaded with the range left to the system default: under LOCALHOST,
  rmw_fastrtps replaces the profile's transports with its own (UDPv4 and shared memory).
  Peers without this profile (a user's ros2 topic echo) still talk to these nodes, over
  UDP on the loopback interface.

  Loaded through FASTRTPS_DEFAULT_PROFILES_FILE (docs/reliability.md says by whom).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>flmpc_loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <!-- participants found by unicast to 127.0.0.1: try the ports of this many of them -->
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="flmpc_loopback_udp_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator>
            <udpv4>
              <address>127.0.0.1</address>
            </udpv4>
          </locator>
        </initialPeersList>
      </builtin>
      <userTransports>
        <transport_id>flmpc_loopback_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
