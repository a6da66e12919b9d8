"""
The choice tuples the nodes' schemas and the set-ups in ``wiring`` share, written once.

Plain data (no rclpy, no pymavlink), so the launch files, the bridges' schemas and the
bench all read the same values.
"""

AUTOPILOTS = ('px4', 'ardupilot')  # the MAVLink bridge's autopilot parameter
MASK_MODES = ('attitude', 'rates', 'attitude_rates')  # SET_ATTITUDE_TARGET fields sent
PX4_DDS_MODES = ('thrust_and_torque', 'body_rate', 'attitude')  # what px4_dds_bridge sends
# px4_dds_bridge's px4_version: the PX4 release whose topic names it uses, or read from the graph
PX4_VERSIONS = ('auto', '1.15', '1.16', '1.17')
LOOP_MODES = ('per_state', 'timer')  # the controller's loop_mode
THRUST_SOURCES = ('parameter', 'topic')  # where a bridge's thrust comes from
