"""
flmpc_ros: feedback-linearization MPC for quadrotor attitude (Yuan, Xu & Li, 2025).

Subpackages, one per role:

- ``flmpc_ros.core``: the model, the feedback linearization and the controllers (no ROS);
- ``flmpc_ros.sim``: scenarios, the in-process simulation, metrics, plots and
  ``flmpc-reproduce`` (no ROS);
- ``flmpc_ros.ros``: topics, frames, parameters, the wiring of every node, the
  controller node and ``flmpc-closed-loop``;
- ``flmpc_ros.bench``: ``flmpc-bench`` and its NMPC peers.

The plant node and the reference node live in ``sim_node``, the MAVLink bridge in
``msg_bridge``. ``test/unit/test_package_layout.py`` checks that ``core`` and ``sim``
import without rclpy.
"""

__version__ = '0.1.0'
