# Case 2 with a model mismatch, for the benchmark and robustness checks: the plant's
# inertias differ from the controller's nominal model (config/quadrotor.yaml) and a
# constant torque disturbance acts on it. Not a case of the paper.
name: case2_mismatch
description: "Case 2 steps; plant Ix, Iy +30 %, Iz -20 %; constant torque disturbance"
duration_s: 5.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: step, value: 0.2, time_s: 0.0, initial: 0.0}
  pitch: {type: step, value: 0.8, time_s: 0.0, initial: 0.0}
  yaw: {type: step, value: 1.3, time_s: 0.0, initial: 0.0}
disturbance: {torque_nm: [0.01, -0.01, 0.005], torque_std_nm: [0.0, 0.0, 0.0], seed: 5}
plant_overrides: {ixx: 0.01261, iyy: 0.01261, izz: 0.0136}
controllers: [flmpc, lmpc, ampc, cascaded]
