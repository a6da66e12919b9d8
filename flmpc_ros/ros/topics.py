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
# diagnostic_msgs/DiagnosticStatus, latched, on each change and every CONTROLLER_STATUS_PERIOD_S:
# whether the controller's outputs are computed on a fresh state (flmpc_ros.ros.controller_status);
# both bridges stream nothing to the autopilot unless it says so
CONTROLLER_STATUS = 'controller/status'
CONTROLLER_STATUS_PERIOD_S = 0.05
THRUST_COMMAND = 'command/thrust'        # std_msgs/Float32, normalized collective thrust 0..1
# mavros_msgs/AttitudeTarget (REP 103 frames) with mavros_output on: remap it to MAVROS's
# /mavros/setpoint_raw/attitude
MAVROS_ATTITUDE_TARGET = 'mavros/attitude_target'

# MAVLink bridge outputs
AUTOPILOT_IMU = 'autopilot/imu'          # sensor_msgs/Imu from ATTITUDE_QUATERNION / HIGHRES_IMU
# geometry_msgs/QuaternionStamped (ATTITUDE_TARGET)
AUTOPILOT_TARGET_ECHO = 'autopilot/attitude_target'
# std_msgs/Float32, s: one-way link latency (TIMESYNC round trip / 2, or the fallback)
AUTOPILOT_LINK_LATENCY = 'autopilot/link_latency'
# std_msgs/Bool, latched: true while the autopilot flies the controller's setpoints (armed in
# its offboard mode; either bridge). The controller builds nothing on an output not flown.
AUTOPILOT_ENGAGED = 'autopilot/engaged'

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
LATCHED = 'latched'  # reliable + transient local, depth 1: a late joiner gets the last state
TOPIC_QOS = {
    STATE_IMU: SENSOR, STATE_ATTITUDE: SENSOR, STATE_RATES: SENSOR, TRUE_STATE_IMU: SENSOR,
    AUTOPILOT_IMU: SENSOR,
    SETPOINT_EULER: RELIABLE, SETPOINT_ATTITUDE: RELIABLE, TORQUE_COMMAND: RELIABLE,
    ATTITUDE_TARGET: RELIABLE, RATE_TARGET: RELIABLE, THRUST_COMMAND: RELIABLE,
    AUTOPILOT_TARGET_ECHO: RELIABLE, DIAGNOSTICS: RELIABLE, CLOCK: RELIABLE,
    AUTOPILOT_LINK_LATENCY: RELIABLE, MAVROS_ATTITUDE_TARGET: RELIABLE,
    AUTOPILOT_ENGAGED: LATCHED, CONTROLLER_STATUS: LATCHED,
}


def qos(topic: str, reliable_state: bool = False):
    """Return the QoS profile for ``topic``; ``reliable_state`` makes state topics reliable too."""
    from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile
    from rclpy.qos import ReliabilityPolicy
    kind = TOPIC_QOS[topic]
    if kind == SENSOR and not reliable_state:
        return qos_profile_sensor_data
    if kind == LATCHED:
        return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    depth = 5 if kind == SENSOR else 10
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


# ----- PX4 over uXRCE-DDS (px4_dds_bridge; docs/px4_dds.md) -------------------------------
# PX4's own topic names, relative to its namespace (PX4_UXRCE_DDS_NS, e.g. px4_1): they are
# absolute in ROS (/fmu/... or /px4_1/fmu/...) whatever the bridge's own namespace, see
# px4_topic(). Newer PX4 releases add a message-version suffix (_v1) to some of them.
PX4_OFFBOARD_CONTROL_MODE = 'fmu/in/offboard_control_mode'          # px4_msgs/OffboardControlMode
PX4_TORQUE_SETPOINT = 'fmu/in/vehicle_torque_setpoint'              # px4_msgs/...TorqueSetpoint
PX4_THRUST_SETPOINT = 'fmu/in/vehicle_thrust_setpoint'              # px4_msgs/...ThrustSetpoint
PX4_RATES_SETPOINT = 'fmu/in/vehicle_rates_setpoint'                # px4_msgs/VehicleRatesSetpoint
PX4_ATTITUDE_SETPOINT = 'fmu/in/vehicle_attitude_setpoint'          # px4_msgs/...AttitudeSetpoint
PX4_VEHICLE_COMMAND = 'fmu/in/vehicle_command'                      # px4_msgs/VehicleCommand
PX4_VEHICLE_ATTITUDE = 'fmu/out/vehicle_attitude'                   # px4_msgs/VehicleAttitude
PX4_ANGULAR_VELOCITY = 'fmu/out/vehicle_angular_velocity'           # px4_msgs/...AngularVelocity
PX4_VEHICLE_STATUS = 'fmu/out/vehicle_status'                       # px4_msgs/VehicleStatus
PX4_VEHICLE_ODOMETRY = 'fmu/out/vehicle_odometry'                   # px4_msgs/VehicleOdometry
PX4_SENSOR_COMBINED = 'fmu/out/sensor_combined'                     # px4_msgs/SensorCombined
PX4_IN_TOPICS = (PX4_OFFBOARD_CONTROL_MODE, PX4_TORQUE_SETPOINT, PX4_THRUST_SETPOINT,
                 PX4_RATES_SETPOINT, PX4_ATTITUDE_SETPOINT, PX4_VEHICLE_COMMAND)
PX4_OUT_TOPICS = (PX4_VEHICLE_ATTITUDE, PX4_ANGULAR_VELOCITY, PX4_VEHICLE_STATUS,
                  PX4_VEHICLE_ODOMETRY, PX4_SENSOR_COMBINED)

# px4_dds_bridge's services (std_srvs/Trigger): the only way it arms or leaves offboard
PX4_ARM_OFFBOARD = 'px4/arm_offboard'    # switch PX4 to offboard, then arm
PX4_DISARM = 'px4/disarm'


def px4_topic(topic: str, px4_namespace: str = '', version: int = 0) -> str:
    """
    Return the ROS name of PX4 topic ``topic`` (one of PX4_IN_TOPICS / PX4_OUT_TOPICS).

    ``px4_namespace``: PX4's PX4_UXRCE_DDS_NS ('' or e.g. 'px4_1'); ``version``: the
    message version that newer PX4 releases append (1 -> ``_v1``; 0: none).
    """
    if topic not in PX4_IN_TOPICS + PX4_OUT_TOPICS:
        raise ValueError(f'{topic!r} is not a PX4 topic of this package')
    if int(version) < 0:
        raise ValueError(f'message version must be >= 0, got {version!r}')
    namespace = (px4_namespace or '').strip().strip('/')
    suffix = f'_v{int(version)}' if int(version) else ''
    return f"/{namespace + '/' if namespace else ''}{topic}{suffix}"


def px4_qos(topic: str):
    """
    Return the QoS of a PX4 topic as PX4's uXRCE-DDS client uses it.

    /fmu/out: PX4 writes best effort + transient local, so readers must be best effort
    (transient local gets the last sample on joining). /fmu/in: PX4 reads best effort +
    volatile; the bridge writes reliable + volatile, which matches such a reader (and a
    reliable one).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    if topic in PX4_OUT_TOPICS:
        return QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if topic in PX4_IN_TOPICS:
        return QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    raise ValueError(f'{topic!r} is not a PX4 topic of this package')


def px4_peer_qos(topic: str):
    """Return the QoS PX4 itself uses on ``topic``: best effort; transient local on /fmu/out."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if topic in PX4_OUT_TOPICS
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=durability)
