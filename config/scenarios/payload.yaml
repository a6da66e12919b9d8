# A payload picked up mid-flight (issue 15, docs/estimator.md): at t = 2 s the plant's
# roll and pitch inertias grow by 40 % (a load hung under the vehicle), while the
# controller's nominal model stays config/quadrotor.yaml. Not a case of the paper.
#
# Chosen:
# - steps before the change (t = 0) so that the model is learnt first, and steps after
#   it (t = 2.5 s), the manoeuvre from which the new inertia can be learnt: at hover
#   the inertia is not observable.
# - the pitch step after the change rides the rate bound, where a stale model
#   overshoots it.
name: payload
description: "Steps at 0 s and 2.5 s; plant Ix, Iy +40 % from t = 2 s"
duration_s: 6.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # phi, theta, psi rad; p, q, r rad/s
reference:
  roll: {type: steps, times_s: [0.0, 2.5], values: [0.3, -0.3], initial: 0.0}
  pitch: {type: steps, times_s: [0.0, 2.5], values: [0.6, -0.4], initial: 0.0}
  yaw: {type: steps, times_s: [0.0, 2.5], values: [0.5, 1.5], initial: 0.0}
plant_changes:
  - {time_s: 2.0, inertia_scale: {ixx: 1.4, iyy: 1.4}}
controllers: [flmpc, lmpc, ampc, cascaded]
