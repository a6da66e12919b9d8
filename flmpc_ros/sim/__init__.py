"""The experiment harness: scenarios, in-process closed loop, metrics, plots; no ROS."""
