"""Replay of recorded flights (PX4 ULogs, rosbag2 bags) through the controllers."""
