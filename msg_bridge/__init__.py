"""MAVLink bridge between the controller node and a PX4/ArduPilot autopilot."""
