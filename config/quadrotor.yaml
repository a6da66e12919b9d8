# Quadrotor physical parameters: the paper's Table 1 (Yuan, Xu & Li, 2025).
# Units and valid ranges are given per line; flmpc_ros/core/config.py QUADROTOR_SCHEMA
# is the machine-readable copy of the same ranges and validates every value.
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    mass: 0.8          # kg, (0, 1000]: vehicle mass m
    ixx: 0.0097        # kg*m^2, (0, 100]: roll moment of inertia Ix
    iyy: 0.0097        # kg*m^2, (0, 100]: pitch moment of inertia Iy
    izz: 0.017         # kg*m^2, (0, 100]: yaw moment of inertia Iz
    arm_length: 0.06   # m, (0, 10]: rotor arm length l
    gravity: 9.81      # m/s^2, (0, 100]: gravitational acceleration g
