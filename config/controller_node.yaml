# The controller node's own parameters; the control settings are config/flmpc.yaml.
# `ros2 run flmpc_ros controller --ros-args --params-file config/flmpc.yaml
# --params-file config/controller_node.yaml`. Every value is a ROS 2 parameter of the node,
# changeable at run time but `managed`; units and valid ranges are given per line, and
# flmpc_ros/ros/controller_node.py NODE_SCHEMA validates every value. The node reads its
# defaults from this file.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    state_input: imu              # -, imu | split: sensor_msgs/Imu on state/imu, or state/attitude + state/rates
    setpoint_input: euler         # -, euler | quaternion: Vector3Stamped on setpoint/euler, or QuaternionStamped on setpoint/attitude
    loop_mode: timer              # -, timer | per_state: one step every ts, or one per state message
    state_timeout_s: 0.1          # s, (0, 10]: an older state gives zero torque and an ERROR diagnostic
    reliable_state: false         # -, reliable QoS on the state topics (lockstep); false: sensor-data QoS
    diagnostics_period_s: 1.0     # s, (0, 60]: period of the /diagnostics report
    delay_compensation: true      # -, predict the state from its stamp to when the torque acts
    actuation_delay_s: 0.0        # s, [0, 0.1]: extra delay after publishing until the torque acts
    estimator_reset: false        # -, set true to return the online model estimate (estimator: rls) to the nominal model
    statistics_window: 1000       # steps, [10, 1e6]: rolling step-time and latency statistics
    mavros_output: none           # -, none | attitude | rates | attitude_rates: mavros_msgs/AttitudeTarget on mavros/attitude_target
    mavros_thrust_source: parameter  # -, parameter | topic: mavros_hover_thrust, or command/thrust (normalized)
    mavros_hover_thrust: 0.5      # -, [0, 1]: AttitudeTarget's normalized thrust from the parameter
    target_divisor: 1             # steps, [1, 1000]: attitude/rate targets (and AttitudeTarget) every Nth step, each only while subscribed
    fifo_priority: 0              # -, [0, 99]: SCHED_FIFO priority of the control loop's own thread (middleware threads stay normal); refused while the host has no core to spare; 0: the normal scheduler
    managed: false                # -, a lifecycle node: unconfigured at start, publishes only while active (start-up only)
