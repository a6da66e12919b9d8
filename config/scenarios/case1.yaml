# Paper case 1 (Yuan, Xu & Li 2025, Section 4, Figure 3): roll oscillation and a
# pitch step from hover, yaw held at 0.
#
# Chosen where the paper is silent (docs/controller.md, "Open points of the paper"):
# - roll sine frequency 0.2 Hz. The paper gives only the 0.5 rad amplitude; at
#   0.2 Hz the reference's peak rate 0.5 * 2 pi * 0.2 = 0.63 rad/s stays well inside
#   the 1.5 rad/s body-rate bound, so the comparison is about tracking, not saturation.
# - phase 0 (the sine starts at 0, matching the hover start) and no offset.
# - duration 10 s: two full periods of the sine.
# - plant integrated at 1 kHz (10 plant steps per Ts = 0.01 s); no noise, no
#   disturbance, no model mismatch.
name: case1
description: "Paper case 1: roll sine 0.5 rad at 0.2 Hz, pitch step 0.2 rad, yaw 0, from hover"
duration_s: 10.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: sine, amplitude: 0.5, frequency_hz: 0.2, phase_rad: 0.0, offset: 0.0}
  pitch: {type: step, value: 0.2, time_s: 0.0, initial: 0.0}
  yaw: {type: constant, value: 0.0}
controllers: [flmpc, lmpc, ampc, cascaded]
