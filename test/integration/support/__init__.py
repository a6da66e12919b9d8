"""Helpers of the integration tests: process control, a ROS client, a MAVLink peer."""
