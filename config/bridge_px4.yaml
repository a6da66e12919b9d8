# mavlink_bridge for PX4 (SITL or vehicle): `ros2 run flmpc_ros mavlink_bridge --ros-args
# --params-file config/bridge_px4.yaml`. Every value is a ROS 2 parameter of the node;
# units and valid ranges are given per line, and msg_bridge/bridge.py BRIDGE_SCHEMA
# validates every value. PX4 takes SET_ATTITUDE_TARGET in OFFBOARD mode only, after the
# stream has run at > 2 Hz; COM_OF_LOSS_T is its stream-loss timeout. See docs/sitl.md.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    autopilot: px4                       # -, one of px4, ardupilot
    connection: udpin:127.0.0.1:14540    # -, pymavlink string: PX4 SITL's offboard link (empty: this default)
    dialect: common                      # -, one of common, ardupilotmega
    source_system: 0                     # -, [0, 255]: own system id; 0: the autopilot's (PX4 SITL: 1)
    source_component: 191                # -, [1, 255]: 191 = MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: 0                     # -, [0, 255]: 0 adopts it from the autopilot's heartbeat
    target_component: 0                  # -, [0, 255]: 0 adopts it from the autopilot's heartbeat
    rate_hz: 50.0                        # Hz, (2.0, 500.0]: SET_ATTITUDE_TARGET rate (PX4 needs > 2)
    mask_mode: rates                     # -, one of attitude, rates, attitude_rates: fields sent
    thrust_source: parameter             # -, one of parameter, topic: hover_thrust or command/thrust
    hover_thrust: 0.5                    # -, [0.0, 1.0]: normalized collective thrust (PX4: MPC_THR_HOVER)
    thrust_scaling: 1.0                  # -, [0.0, 10.0]: factor before clamping to [0, 1]
    setpoint_timeout: 0.2                # s, (0.0, 10.0]: older controller setpoints stop the stream
    state_timeout: 0.5                   # s, (0.0, 10.0]: no attitude from the autopilot this long stops the stream
    telemetry_rate_hz: 100.0             # Hz, (0.0, 1000.0]: ATTITUDE_QUATERNION, ATTITUDE, HIGHRES_IMU
    target_echo_rate_hz: 10.0            # Hz, [0.0, 100.0]: ATTITUDE_TARGET echo; 0: not requested
    request_highres_imu: true            # -, ask for HIGHRES_IMU (PX4 offers it)
    heartbeat_timeout: 3.0               # s, (0.0, 60.0]: no heartbeat this long: link lost, reconnect
    reconnect_min: 0.5                   # s, (0.0, 60.0]: first reconnect backoff
    reconnect_max: 8.0                   # s, (0.0, 600.0]: largest reconnect backoff
    poll_rate_hz: 200.0                  # Hz, (0.0, 2000.0]: how often the link is read
    signing_key_file: ''                 # -, signing key file (64 hex digits, 32 bytes or a passphrase); '': off
    signing_required: false              # -, drop and count unsigned or badly signed incoming messages
    timesync_rate_hz: 5.0                # Hz, [0.0, 50.0]: TIMESYNC requests measuring the round trip (PX4 answers TIMESYNC); 0: none
    fallback_link_latency_s: 0.01        # s, [0.0, 1.0]: one-way latency published while no TIMESYNC answer arrives
    frame_id: base_link                  # -, frame_id of autopilot/imu (body FLU)
    reliable_state: false                # -, reliable QoS on autopilot/imu; false: sensor-data QoS
    managed: false                       # -, a lifecycle node: link opened on configure, stream and topics only while active
