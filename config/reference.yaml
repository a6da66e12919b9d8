# The reference node: `ros2 run flmpc_ros reference --ros-args --params-file
# config/reference.yaml`. Units and valid ranges are given per line;
# sim_node/reference.py REFERENCE_SCHEMA validates every value. The node reads its
# defaults from this file.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    scenario: case2               # -, shipped scenario name (case1, case2, case3) or a scenario file
    rate_hz: 100.0                # Hz, [0.1, 1e4]: publish rate when not on sim time
    wait_subscribers: 0           # -, [0, 100]: publish only with this many matched subscribers of the setpoint
