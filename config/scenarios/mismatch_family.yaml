# The model-mismatch family (issue 15, docs/estimator.md): the case-2 steps against a
# plant whose inertias are all scaled by 0.7 ... 1.3 from the controller's nominal model
# (config/quadrotor.yaml), each scale clean and with a constant torque disturbance plus
# measurement noise. Run as one scenario it is the nominal case; `flmpc-reproduce
# --family` expands the `family` block into one run per (variant, scale).
#
# Chosen for the sweep:
# - the case-2 steps (roll 0.2, pitch 0.8, yaw 1.3 rad at t = 0): pitch and yaw ride
#   the 1.5 rad/s bound, where an inertia error shows as a rate overshoot.
# - disturbance 0.02 N*m on each axis (2 % of the torque bound); noise 0.005 rad on the
#   angles and 0.01 rad/s on the rates (a small gyro at 100 Hz), fixed seeds.
name: mismatch_family
description: "Case 2 steps; plant inertias scaled 0.7 ... 1.3; clean and disturbed + noisy"
duration_s: 5.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: step, value: 0.2, time_s: 0.0, initial: 0.0}
  pitch: {type: step, value: 0.8, time_s: 0.0, initial: 0.0}
  yaw: {type: step, value: 1.3, time_s: 0.0, initial: 0.0}
family:
  scales: [0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3]
  axes: [ixx, iyy, izz]
  variants:
    clean: {}
    disturbed:
      disturbance: {torque_nm: [0.02, 0.02, 0.02], torque_std_nm: [0.0, 0.0, 0.0], seed: 5}
      noise: {angle_std_rad: [0.005, 0.005, 0.005], rate_std_rad_s: [0.01, 0.01, 0.01], seed: 7}
controllers: [flmpc, lmpc, ampc, cascaded]
