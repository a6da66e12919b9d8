# A tumbled vehicle: the plant starts spinning at 100 rad/s about an axis between roll
# and pitch, from an attitude well away from level, with the reference level. No step
# of the paper comes near this: the controller's recovery supervisor stops the spin and
# brings the vehicle back (docs/controller.md#recovery). The bound the recovery is held
# to is |I omega_0| / U_max + pi / omega_max + 1.5 s, about 4.6 s here.
#
# - duration 8 s: the bound plus time to show the vehicle stays level.
# - plant integrated at 1 kHz; no noise, no disturbance, no model mismatch.
name: tumble
description: "Recovery: from (1.0, -0.5, 2.0) rad spinning at 100 rad/s (80, 60, 0), reference level"
duration_s: 8.0
plant_rate_hz: 1000
initial_state: [1.0, -0.5, 2.0, 80.0, 60.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: constant, value: 0.0}
  pitch: {type: constant, value: 0.0}
  yaw: {type: constant, value: 0.0}
controllers: [flmpc, lmpc, ampc, cascaded]
