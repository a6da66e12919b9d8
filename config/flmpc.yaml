# Controller settings. Every value is a ROS 2 parameter of the controller node
# and is read the same way by the library and flmpc-reproduce.
# Units and valid ranges are given per line; flmpc_ros/core/config.py CONTROLLER_SCHEMA
# validates every value. State-weight order for FLMPC is z = (phi, phi_dot,
# theta, theta_dot, psi, psi_dot); for LMPC/AMPC it is x = (phi, theta, psi, p, q, r).
# Precedence: every section of the shipped files is /**, and the launch files and
# flmpc-closed-loop give their overrides after these files, under /** too, so an
# override wins whatever the order of the files (docs/configuration.md).
/**:
  ros__parameters:
    controller_type: flmpc        # -, one of flmpc, lmpc, ampc, cascaded, flmpc_rate
    ts: 0.01                      # s, (0, 1]: control period Ts (paper: 0.01)
    prediction_horizon: 10        # steps, [1, 200]: Np (paper: 10)
    control_horizon: 10           # steps, [1, Np]: Nc (paper: 10)
    fl_gains: [1.414, 1.414, 1.414]  # 1/s, (0, 20]: k1..k3, damping k/2 = 0.707 (paper)
    torque_min: [-1.0, -1.0, -1.0]   # N*m, [-100, 0]: U_min; the paper's [-1, 1] bounds U (docs/controller.md)
    torque_max: [1.0, 1.0, 1.0]      # N*m, [0, 100]: U_max
    rate_min: [-1.5, -1.5, -1.5]     # rad/s, [-50, 0]: omega_min (paper: -1.5)
    rate_max: [1.5, 1.5, 1.5]        # rad/s, [0, 50]: omega_max (paper: 1.5)
    constraint_mode: exact        # -, exact | paper: exact polytopes via M^-1, or eq. 30-31 boxes
    mn_along_horizon: true        # -, true: M, N at the states predicted by the shifted previous plan (paper: M[k+i-1]); false: held at z[k]
    rate_constraint: hard         # -, hard | soft: hard rate bounds (paper), or with an exact-penalty slack (slower OSQP convergence)
    rate_slack_weight: 1000.0      # 1/(rad/s)^2, (0, 1e12]: slack weight (quadratic and linear)
    theta_guard_deg: 85.0         # deg, (0, 89.99]: |theta| above which the FL law is guarded
    theta_guard_mode: saturate    # -, saturate | fail
    yaw_wrap: true                # -, track yaw the shortest way round (+-pi)
    flmpc:
      s: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]        # -, [0, 1e9]: paper S
      q: [100.0, 1.0, 100.0, 1.0, 25.0, 1.0]   # -, [0, 1e9]: paper Q
      r: [0.001, 0.001, 0.001]                 # -, (0, 1e9]: paper R
    lmpc:
      s: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]        # -, [0, 1e9]: paper S for LMPC/AMPC
      q: [100.0, 100.0, 25.0, 1.0, 1.0, 1.0]   # -, [0, 1e9]: paper Q for LMPC/AMPC
      r: [10.0, 10.0, 10.0]                    # -, (0, 1e9]: paper R for LMPC/AMPC
    ampc:
      s: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]        # -, [0, 1e9]
      q: [100.0, 100.0, 25.0, 1.0, 1.0, 1.0]   # -, [0, 1e9]
      r: [10.0, 10.0, 10.0]                    # -, (0, 1e9]
    # flmpc_rate: FLMPC on the autopilot's plant; z = (phi, phi_dot, theta, theta_dot, psi, psi_dot)
    flmpc_rate:
      s: [400.0, 1.2, 400.0, 1.2, 400.0, 1.2]  # -, [0, 1e9]: terminal weight S
      q: [100.0, 0.3, 100.0, 0.3, 100.0, 0.3]  # -, [0, 1e9]: stage weight Q
      r: [1.0, 1.0, 1.0]                       # -, (0, 1e9]: weight R on the Euler-rate command increments
      prediction_horizon: 40                   # steps, [0, 400]: Np of flmpc_rate (0: prediction_horizon)
      control_horizon: 6                       # steps, [0, 400]: Nc of flmpc_rate (0: control_horizon)
      reference_factor: 2.0                    # -, [0, 50]: reference time / (rate loop 63 % time x (1 + uncertainty))
      reference_min_s: 0.05                    # s, [0, 10]: the reference time at least this
      short_lags: false                        # -, plan on lag / (1 + uncertainty): robust to a loop that much faster or slower, and slow (docs/autopilot_controller.md, robustness)
    # the autopilot's rate loop per axis (roll, pitch, yaw): dead time, then two lags in series
    # (docs/autopilot_controller.md; flmpc-identify fits them from a log)
    rate_loop_tau_s: [0.025, 0.025, 0.025]   # s, [0, 2]: first lag (0 with tau2 0: ideal)
    rate_loop_tau2_s: [0.0, 0.0, 0.0]        # s, [0, 2]: second lag (0: first order)
    rate_loop_delay_s: [0.0, 0.0, 0.0]       # s, [0, 0.2]: dead time, rounded to Ts
    rate_loop_uncertainty: 1.0    # -, [0, 10]: relative uncertainty of that model's time (until identified)
    rate_loop_identify: false     # -, identify the rate loop online, use it once confident (docs/autopilot_controller.md: not yet reliable in closed loop)
    link_delay_s: 0.02            # s, [0, 1]: one-way link delay until the bridge measures one
    target_lookahead_s: 0.1       # s, [0, 10]: attitude target this far along the prediction (<= Np Ts)
    cascaded:
      attitude_p: [6.5, 6.5, 2.8]              # 1/s, [0, 100]: PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P
      rate_p: [0.15, 0.15, 0.2]                # N*m/(rad/s), [0, 100]
      rate_i: [0.2, 0.2, 0.1]                  # N*m/rad, [0, 100]
      rate_d: [0.003, 0.003, 0.0]              # N*m/(rad/s^2), [0, 100]
      integrator_limit: [0.3, 0.3, 0.3]        # N*m, [0, 100]: PX4 MC_RR_INT_LIM style clamp
    # model-error estimate and rate back-off (docs/estimator.md); none keeps the paper's FLMPC
    estimator: none               # -, none | rls: learn 1/I of each axis online (FLMPC, AMPC; LMPC ignores it)
    rate_margin: [0.0, 0.0, 0.0]  # rad/s, [0, 50]: back-off of the rate bounds by hand, below the smaller bound (the estimator raises it to at most a quarter of the bound)
    rls:
      forgetting: 0.98            # -, (0.5, 1]: forgetting factor lambda (1/I only on excited samples)
      inertia_scale_range: [0.5, 2.0]  # -, (0, 100]: estimate clipped to these times the nominal inertia
      prior_std: 0.3              # -, (0, 10]: relative std of 1/I at start and after a detected change
      accel_noise_std: 2.0        # rad/s^2, (0, 1e6]: std of the measured angular acceleration
      disturbance_max: 0.1        # N*m, (0, 100]: disturbance bound (prior std, clip)
      excitation: 0.15            # -, [0, 1]: |U| / U_max from which a sample informs 1/I
      change_threshold: 6.0       # -, (0, 1e6]: innovation in std that resets the covariance
      margin_sigmas: 3.0          # -, [0, 100]: rate back-off in std of the estimate; 0 = none
    # recovery from any attitude and spin (docs/controller.md#recovery): a supervisor around the controller
    recovery:
      enabled: true               # -, outside the controller's region the recovery law flies
      pitch_entry_deg: 80.0       # deg, (0, 89.99]: |pitch| above this enters recovery
      pitch_handback_deg: 70.0    # deg, (0, 89.99]: |pitch| below this for a hand-back (< pitch_entry_deg)
      rate_entry_factor: 3.0      # -, [1, 1000]: a body rate beyond this times its bound enters recovery
      rate_handback_factor: 0.5   # -, (0, 1000]: every rate within this times its bound for a hand-back
      failure_streak: 10          # steps, [1, 1e6]: this many steps in a row with no QP solution (not even soft-bound) enter recovery
      handback_attitude_error_rad: 0.2  # rad, (0, 3.141592653589793]: rotation to the reference below this for a hand-back
      attitude_entry_rad: 2.0     # rad, (0, 3.141592653589793]: a rotation to the reference above this enters recovery
      handback_dwell_s: 0.2       # s, [0, 10]: time inside the hand-back region before the hand-back
      handback_max_state_age_s: 0.05  # s, (0, 10]: an older state (the node's age) restarts the dwell
      handback_blend_s: 0.2       # s, [0, 10]: after a hand-back, torque steps slew-limited for this long
      handback_torque_slew_nm_s: 20.0  # N*m/s, (0, 1e6]: largest torque rate of change while blending
      attitude_p: [6.0, 6.0, 5.0]      # 1/s, (0, 100]: recovery law's quaternion attitude P gain
      rate_gain: [20.0, 20.0, 20.0]    # 1/s, (0, 1000]: recovery law's rate gain, U = I gain (rate_sp - rate)
    solver: daqp                  # -, daqp | osqp: the QP solver (docs/performance.md)
    daqp:
      iter_limit: 1000            # -, [1, 1e6]: DAQP iteration limit
    osqp:
      eps_abs: 1.0e-6             # -, (0, 1]: absolute tolerance
      eps_rel: 1.0e-6             # -, [0, 1]: relative tolerance
      max_iter: 4000              # -, [1, 1e6]: iteration limit
      warm_start: true            # -, warm-start from the previous solution
      polish: false               # -, polish the solution (active-set refinement; osqp 1.1 prints when it skips)
