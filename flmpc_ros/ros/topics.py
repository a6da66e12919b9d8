"""
Every topic and service name of the package, and its QoS, in one place.

Names are relative, so a node's namespace (``__ns:=/uav1``) moves them all;
only /clock and /diagnostics are absolute, as ROS 2 expects. QoS follows
REP 2003: sensor-data QoS (best effort, keep last 5) for state, reliable QoS
(keep last 10) for setpoints and commands. In lockstep simulation every message
must arrive, so the state topics switch to reliable there.

This module imports rclpy only inside ``qos()``, so the core stays ROS-free.
"""

# state of the vehicle (REP 103: ENU world, FLU body)
STATE_IMU = 'state/imu'                  # sensor_msgs/Imu: orientation + angular_velocity
STATE_ATTITUDE = 'state/attitude'        # geometry_msgs/QuaternionStamped
STATE_RATES = 'state/rates'              # geometry_msgs/Vector3Stamped, body FLU, rad/s
TRUE_STATE_IMU = 'sim/true_imu'          # sensor_msgs/Imu: noise-free plant state (sim only)

# setpoints to the controller
SETPOINT_EULER = 'setpoint/euler'        # geometry_msgs/Vector3Stamped: REP 103 roll, pitch, yaw
SETPOINT_ATTITUDE = 'setpoint/attitude'  # geometry_msgs/QuaternionStamped

# controller outputs
TORQUE_COMMAND = 'command/torque'        # geometry_msgs/WrenchStamped, torque in body FLU
# geometry_msgs/QuaternionStamped, next-step attitude
ATTITUDE_TARGET = 'controller/attitude_target'
RATE_TARGET = 'controller/rate_target'   # geometry_msgs/Vector3Stamped, next-step body rates FLU
THRUST_COMMAND = 'command/thrust'        # std_msgs/Float32, normalized collective thrust 0..1

# MAVLink bridge outputs
AUTOPILOT_IMU = 'autopilot/imu'          # sensor_msgs/Imu from ATTITUDE_QUATERNION / HIGHRES_IMU
# geometry_msgs/QuaternionStamped (ATTITUDE_TARGET)
AUTOPILOT_TARGET_ECHO = 'autopilot/attitude_target'

# frame ids (REP 105): the body (FLU) and the world (ENU) frame of every stamped message
BODY_FRAME_ID = 'base_link'
WORLD_FRAME_ID = 'map'

# graph-wide
DIAGNOSTICS = '/diagnostics'             # diagnostic_msgs/DiagnosticArray
CLOCK = '/clock'                         # rosgraph_msgs/Clock

# services
SIM_RESET = 'sim/reset'                  # std_srvs/Trigger

SENSOR = 'sensor'
RELIABLE = 'reliable'
TOPIC_QOS = {
    STATE_IMU: SENSOR, STATE_ATTITUDE: SENSOR, STATE_RATES: SENSOR, TRUE_STATE_IMU: SENSOR,
    AUTOPILOT_IMU: SENSOR,
    SETPOINT_EULER: RELIABLE, SETPOINT_ATTITUDE: RELIABLE, TORQUE_COMMAND: RELIABLE,
    ATTITUDE_TARGET: RELIABLE, RATE_TARGET: RELIABLE, THRUST_COMMAND: RELIABLE,
    AUTOPILOT_TARGET_ECHO: RELIABLE, DIAGNOSTICS: RELIABLE, CLOCK: RELIABLE,
}


def qos(topic: str, reliable_state: bool = False):
    """Return the QoS profile for ``topic``; ``reliable_state`` makes state topics reliable too."""
    from rclpy.qos import qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
    kind = TOPIC_QOS[topic]
    if kind == SENSOR and not reliable_state:
        return qos_profile_sensor_data
    depth = 5 if kind == SENSOR else 10
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
