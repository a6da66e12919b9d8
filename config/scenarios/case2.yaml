# Paper case 2 (Yuan, Xu & Li 2025, Section 4, Figure 4, Table 2): simultaneous
# steps of roll 0.2, pitch 0.8 and yaw 1.3 rad from hover. Table 2 is computed
# from this case.
#
# Chosen where the paper is silent:
# - all three steps at t = 0 (the paper applies them "while in hover").
# - duration 5 s: the slowest published response time is 2.7 s (LMPC pitch).
# - plant integrated at 1 kHz; no noise, no disturbance, no model mismatch.
name: case2
description: "Paper case 2: steps roll 0.2, pitch 0.8, yaw 1.3 rad at t = 0 from hover"
duration_s: 5.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: step, value: 0.2, time_s: 0.0, initial: 0.0}
  pitch: {type: step, value: 0.8, time_s: 0.0, initial: 0.0}
  yaw: {type: step, value: 1.3, time_s: 0.0, initial: 0.0}
controllers: [flmpc, lmpc, ampc, cascaded]
