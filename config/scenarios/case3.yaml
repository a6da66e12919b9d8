# Paper case 3 (Yuan, Xu & Li 2025, Section 4, Figures 5-6): a 1 rad step on
# each angle in turn, each held, under white noise of std 0.01 rad on each angle.
#
# Chosen where the paper is silent:
# - step times: roll at 0 s, pitch at 1.5 s, yaw at 3.0 s ("in turn").
# - the noise is measurement noise: the controller sees angle + N(0, 0.01^2)
#   while the plant is undisturbed. The paper calls it an "external white noise
#   disturbance ... on each angle"; an angle cannot be pushed directly by a
#   torque-driven plant, so noise on the measured angle is the reading used.
#   It is drawn once per control step (Ts), with a fixed seed so runs repeat.
# - no noise on the rates (the paper names only the angles).
# - duration 10 s: the last step is at 3 s, so 5-10 s is a steady hold, which is
#   what the peak_error_last_half_rad metric inspects.
# - plant integrated at 1 kHz; no torque disturbance, no model mismatch.
name: case3
description: "Paper case 3: 1 rad steps roll 0 s, pitch 1.5 s, yaw 3 s; 0.01 rad angle noise"
duration_s: 10.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: step, value: 1.0, time_s: 0.0, initial: 0.0}
  pitch: {type: step, value: 1.0, time_s: 1.5, initial: 0.0}
  yaw: {type: step, value: 1.0, time_s: 3.0, initial: 0.0}
noise: {angle_std_rad: [0.01, 0.01, 0.01], rate_std_rad_s: [0.0, 0.0, 0.0], seed: 3}
controllers: [flmpc, lmpc, ampc, cascaded]
