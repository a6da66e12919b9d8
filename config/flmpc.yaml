# Controller settings. Every value is a ROS 2 parameter of the controller node
# and is read the same way by the library and flmpc-reproduce.
# Units and valid ranges are given per line; flmpc_ros/config.py CONTROLLER_SCHEMA
# validates every value. State-weight order for FLMPC is z = (phi, phi_dot,
# theta, theta_dot, psi, psi_dot); for LMPC/AMPC it is x = (phi, theta, psi, p, q, r).
/**:
  ros__parameters:
    controller_type: flmpc        # -, one of flmpc, lmpc, ampc, cascaded
    ts: 0.01                      # s, (0, 1]: control period Ts (paper: 0.01)
    prediction_horizon: 10        # steps, [1, 200]: Np (paper: 10)
    control_horizon: 10           # steps, [1, Np]: Nc (paper: 10)
    fl_gains: [1.414, 1.414, 1.414]  # 1/s, (0, 20]: k1..k3, damping k/2 = 0.707 (paper)
    torque_min: [-1.0, -1.0, -1.0]   # N*m, [-100, 0]: U_min; the paper's [-1, 1] bounds U (see README)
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
    cascaded:
      attitude_p: [6.5, 6.5, 2.8]              # 1/s, [0, 100]: PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P
      rate_p: [0.15, 0.15, 0.2]                # N*m/(rad/s), [0, 100]
      rate_i: [0.2, 0.2, 0.1]                  # N*m/rad, [0, 100]
      rate_d: [0.003, 0.003, 0.0]              # N*m/(rad/s^2), [0, 100]
      integrator_limit: [0.3, 0.3, 0.3]        # N*m, [0, 100]: PX4 MC_RR_INT_LIM style clamp
    solver: daqp                  # -, daqp | osqp: the QP solver (daqp measured faster here; README, Performance)
    daqp:
      iter_limit: 1000            # -, [1, 1e6]: DAQP iteration limit
    osqp:
      eps_abs: 1.0e-6             # -, (0, 1]: absolute tolerance
      eps_rel: 1.0e-6             # -, [0, 1]: relative tolerance
      max_iter: 4000              # -, [1, 1e6]: iteration limit
      warm_start: true            # -, warm-start from the previous solution
      polish: false               # -, polish the solution (active-set refinement; osqp 1.1 prints when it skips)
