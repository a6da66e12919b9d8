"""
ROS 2 nodes: thin adapters between topics and the pure-Python control core.

Only this sub-package (and ``flmpc_ros.topics.qos``) imports rclpy; the core
stays usable without ROS.
"""
