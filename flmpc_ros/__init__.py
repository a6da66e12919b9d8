"""
flmpc_ros: feedback-linearization MPC for quadrotor attitude (Yuan, Xu & Li, 2025).

The control core in this package is plain Python (numpy, scipy, osqp) and never
imports rclpy; the ROS 2 nodes are thin adapters over it.
"""

__version__ = '0.1.0'
