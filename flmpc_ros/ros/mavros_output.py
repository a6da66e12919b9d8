"""
The controller's MAVROS drop-in: its next-step targets as ``mavros_msgs/AttitudeTarget``.

With ``mavros_output`` set (attitude, rates or attitude_rates) the controller also
publishes ``mavros/attitude_target`` (remap it to ``/mavros/setpoint_raw/attitude``) with
that type_mask, and a thrust from ``mavros_hover_thrust`` or ``command/thrust``; a thrust
older than ``state_timeout_s`` sends nothing, so MAVROS's offboard failsafe acts. With
``mavros_output: none`` the node holds a ``NoMavrosOutput``, which wants nothing and
publishes nothing, so the loop never asks which one it has.
"""

from collections import Counter
import math

from flmpc_ros.ros import topics
from flmpc_ros.ros.messages import NS_PER_S, set_xyz, set_xyzw, stamp_header
from std_msgs.msg import Float32

COUNT_KEYS = ('published', 'not_sent_thrust_stale', 'not_sent_invalid')


def mavros_attitude_target_type():
    """Return mavros_msgs/AttitudeTarget; ValueError saying where to get it if absent."""
    try:
        from mavros_msgs.msg import AttitudeTarget
    except ImportError as error:
        raise ValueError('mavros_output needs mavros_msgs: a ROS install with MAVROS, or the '
                         'subset scripts/env.sh builds (interfaces/)') from error
    return AttitudeTarget


class NoMavrosOutput:
    """``mavros_output: none``: nothing wanted, nothing published, nothing reported."""

    def wanted(self) -> bool:
        """Say whether a target should be built for this output (never)."""
        return False

    def publish(self, attitude_xyzw, rates_flu, stamp) -> None:
        """Publish nothing."""

    def destroy(self) -> None:
        """Destroy nothing."""

    def diagnostic_values(self) -> dict:
        """Report nothing."""
        return {}


class MavrosOutput:
    """
    The AttitudeTarget publisher of a node and its thrust input.

    ``node`` provides ``make_publisher(msg_type, topic, qos)`` (lifecycle or not),
    ``destroy_made_publisher(publisher)``, ``publish_timed(publisher, msg)`` and
    ``_option(name)``.
    """

    def __init__(self, node, counts: Counter):
        from msg_bridge.mavros_encode import attitude_target_fields  # the drop-in's fields
        self.node = node
        self.counts = counts
        self._fields = attitude_target_fields
        self._thrust = None  # (value, received Time) of command/thrust
        self._thrust_sub = None
        self.publisher = node.make_publisher(
            mavros_attitude_target_type(), topics.MAVROS_ATTITUDE_TARGET,
            topics.qos(topics.MAVROS_ATTITUDE_TARGET))
        if node._option('mavros_thrust_source') == 'topic':
            self._thrust_sub = node.create_subscription(
                Float32, topics.THRUST_COMMAND, self._on_thrust,
                topics.qos(topics.THRUST_COMMAND))

    def wanted(self) -> bool:
        """Say whether anyone subscribes to the AttitudeTarget."""
        return bool(self.publisher.get_subscription_count())

    def destroy(self) -> None:
        """Destroy the publisher and the thrust subscription."""
        self.node.destroy_made_publisher(self.publisher)
        if self._thrust_sub is not None:
            self.node.destroy_subscription(self._thrust_sub)
        self._thrust_sub = self._thrust = None

    def _on_thrust(self, msg: Float32) -> None:
        self._thrust = (float(msg.data), self.node.get_clock().now())

    def _thrust_value(self):
        """Return the normalized thrust to send, or None when the topic's is stale or missing."""
        option = self.node._option
        if option('mavros_thrust_source') == 'parameter':
            return option('mavros_hover_thrust')
        held = self._thrust
        age = math.inf if held is None else \
            (self.node.get_clock().now() - held[1]).nanoseconds / NS_PER_S
        return None if age > option('state_timeout_s') else held[0]

    def publish(self, attitude_xyzw, rates_flu, stamp) -> None:
        """Publish the targets as AttitudeTarget (``msg_bridge.mavros_encode``'s fields)."""
        thrust = self._thrust_value()
        if thrust is None:
            self.counts['not_sent_thrust_stale'] += 1
            return  # nothing, rather than a stale thrust: MAVROS's offboard failsafe acts
        try:
            fields = self._fields(self.node._option('mavros_output'), attitude_xyzw,
                                  rates_flu, thrust)
        except ValueError as error:
            self.counts['not_sent_invalid'] += 1
            self.node.get_logger().warning(f'AttitudeTarget not sent: {error}',
                                           throttle_duration_sec=1.0)
            return
        msg = stamp_header(self.publisher.msg_type(), stamp, topics.WORLD_FRAME_ID)
        msg.type_mask = fields.type_mask
        set_xyzw(msg.orientation, fields.orientation_xyzw)
        set_xyz(msg.body_rate, fields.body_rate_flu)
        msg.thrust = float(fields.thrust)
        self.node.publish_timed(self.publisher, msg)
        self.counts['published'] += 1

    def diagnostic_values(self) -> dict:
        """``mavros.<count>`` for the diagnostics."""
        return {f'mavros.{key}': self.counts[key] for key in COUNT_KEYS}
