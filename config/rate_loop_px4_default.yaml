# flmpc_rate behind a PX4 whose rate loop has not been identified yet: the loop of PX4's
# default rate gains (MC_*RATE_P/I/D/K, the 2 Hz yaw-torque low-pass, 30 ms motors) as
# flmpc-identify fits it on the PX4-like test vehicle (roll/pitch 63 % at 0.075 s, yaw at
# 0.285 s), taken as known only to within 4x each way: the robust setting, which converged
# from 0.25x to 4x on every axis and is 3-4 times slower than a fitted model
# (docs/autopilot_controller.md, the robustness table). Fit your vehicle's loop from a log
# with flmpc-identify and fly that file instead once you have one.
#   ros2 launch flmpc_ros sitl.launch.py autopilot:=px4 mask_mode:=rates controller_params:=rate_loop_px4_default.yaml
/**:
  ros__parameters:
    rate_loop_tau_s: [0.031, 0.032, 0.094]   # s, [0, 2]: first lag
    rate_loop_tau2_s: [0.031, 0.032, 0.094]  # s, [0, 2]: second lag
    rate_loop_delay_s: [0.008, 0.007, 0.085] # s, [0, 0.2]: dead time
    rate_loop_uncertainty: 3.0               # -, [0, 10]: a model known to within 4x each way
    rate_margin: [0.24, 0.2, 0.26]           # rad/s, [0, 50]: the bounds backed off by the loop's peak gain (1.19, 1.16, 1.21)
    flmpc_rate:
      short_lags: true                       # -, plan on the lags / (1 + uncertainty)
      reference_factor: 3.0                  # -, [0, 50]: reference time / (63 % time x (1 + uncertainty))
