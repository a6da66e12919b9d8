"""The ROS 2 side: names and QoS, frames, parameters, wiring, the controller node."""
