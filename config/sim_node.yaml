# sim_node's fixed parameters: `ros2 run flmpc_ros sim_node --ros-args --params-file
# config/sim_node.yaml`. The noise, disturbance, initial state and inertia overrides
# default to the chosen scenario's values (config/scenarios/*.yaml; zeros without one).
# Units and valid ranges are given per line; sim_node/sim_node.py SIM_SCHEMA validates
# every value. The node reads its defaults from this file.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    scenario: ''                    # -, shipped scenario name (case1..case3) or a scenario file; '' for none
    rate_hz: 1000.0                 # Hz, [1, 1e5]: plant integration rate, one RK4 step of 1/rate_hz
    state_rate_hz: 250.0            # Hz, [0.1, 1e5]: real time: rate of the state topics
    lockstep: false                 # -, own /clock and advance only on torque commands stamped with the state
    control_period_s: 0.01          # s, (0, 1]: lockstep: plant time advanced per torque command
    lockstep_timeout_s: 1.0         # s, (0, 600]: lockstep: wall time without an answer before re-sending
    lockstep_wait_setpoint: false   # -, lockstep: send the state of t only once a setpoint stamped t has arrived
    lockstep_setpoint_settle_s: 0.002  # s, [0, 1]: lockstep: wait between that setpoint and the state
    lockstep_wait_subscribers: 0    # -, [0, 100]: lockstep: matched subscribers of sim/true_imu before t = 0
    realtime_wait_subscribers: 0    # -, [0, 100]: real time: hold the run until state/imu has this many subscribers and command/torque a publisher
    max_sim_time_s: 0.0             # s, [0, 1e7]: stop (exit code 0) at this plant time; 0 = run forever
    torque_timeout_s: 0.1           # s, [0, 600]: real time: no torque command for this long -> zero torque (counted); 0 = hold forever
