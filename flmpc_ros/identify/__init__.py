"""flmpc-identify: the autopilot's rate loop from a log, as a parameter file for flmpc_rate."""
