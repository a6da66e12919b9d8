"""ROS 2 node that integrates the core's nonlinear quadrotor plant (flmpc_ros.core.model)."""
