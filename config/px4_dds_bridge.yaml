# px4_dds_bridge for PX4 over uXRCE-DDS (SITL or vehicle): `ros2 run flmpc_ros px4_dds_bridge
# --ros-args --params-file config/px4_dds_bridge.yaml`. Every value is a ROS 2 parameter of
# the node; units and valid ranges are given per line, and msg_bridge/px4_dds_bridge.py
# PX4_DDS_SCHEMA validates every value. PX4 enters and stays in offboard only while
# OffboardControlMode streams (> 2 Hz; COM_OF_LOSS_T is its loss timeout). See docs/px4_dds.md.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    mode: thrust_and_torque              # -, one of thrust_and_torque, body_rate, attitude: what PX4 gets
    px4_namespace: ''                    # -, PX4's PX4_UXRCE_DDS_NS ('' or e.g. px4_1 for /px4_1/fmu/...)
    px4_version: auto                    # -, one of auto, 1.15, 1.16, 1.17: whose topic names (auto: read from the graph)
    state_source: odometry               # -, one of odometry, attitude_sensor_combined, attitude_angular_velocity: the vehicle state
    managed: false                       # -, true: a lifecycle node, sending PX4 nothing unless active
    stream_rate_hz: 50.0                 # Hz, [10.0, 500.0]: OffboardControlMode rate
    torque_max_nm: [1.0, 1.0, 1.0]       # N*m, (0.0, 100.0] per axis: the body torque PX4's +-1 stands for
    thrust_source: parameter             # -, one of parameter, topic: hover_thrust or command/thrust
    thrust_units: normalized             # -, one of normalized, newton: units of command/thrust
    hover_thrust: 0.5                    # -, [0.0, 1.0]: normalized hover thrust (PX4: MPC_THR_HOVER)
    hover_thrust_n: 9.81                 # N, (0.0, 10000.0]: thrust at hover (mass x g), for newton
    setpoint_timeout: 0.2                # s, (0.0, 10.0]: older controller outputs stop the stream
    state_timeout: 0.2                   # s, (0.0, 10.0]: older PX4 samples are dropped; no newer state stops the stream
    attitude_pairing_s: 0.02             # s, (0.0, 1.0]: largest attitude/rates sample skew in one Imu
    target_system: 1                     # -, [1, 255]: PX4's MAV_SYS_ID (VehicleCommand target)
    target_component: 1                  # -, [1, 255]: PX4's component id (VehicleCommand target)
    source_system: 1                     # -, [1, 255]: own system id in VehicleCommand
    source_component: 191                # -, [1, 65535]: own component id (191: onboard computer)
    frame_id: base_link                  # -, frame_id of autopilot/imu (body FLU)
    reliable_state: false                # -, reliable QoS on autopilot/imu; false: sensor-data QoS
