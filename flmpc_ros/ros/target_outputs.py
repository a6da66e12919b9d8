"""
The controller's next-step targets: ``target/attitude`` and ``target/rates``.

An autopilot's bridge flies these (the attitude the plan reaches one step ahead, in the
world frame, and the body rates in FLU). Each is built and sent only while someone
subscribes, and both are dropped when either is not finite: the torque, which went out
first, is the loop's output; the targets are a by-product.
"""

from collections import Counter

from flmpc_ros.ros import frames, topics
from flmpc_ros.ros.messages import quaternion_stamped, vector_stamped
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
import numpy as np


class TargetOutputs:
    """
    The two target publishers of a node, and their counts.

    ``node`` provides ``make_publisher(msg_type, topic, qos)`` (lifecycle or not) and
    ``publish_timed(publisher, msg)``; ``counts`` gets 'attitude' and 'rate' per message
    sent.
    """

    def __init__(self, node, counts: Counter):
        self.node = node
        self.counts = counts
        self.attitude_pub = node.make_publisher(
            QuaternionStamped, topics.ATTITUDE_TARGET, topics.qos(topics.ATTITUDE_TARGET))
        self.rate_pub = node.make_publisher(
            Vector3Stamped, topics.RATE_TARGET, topics.qos(topics.RATE_TARGET))
        # built once and refilled each cycle: a publish serializes the message at once
        self._attitude_msg = QuaternionStamped()
        self._attitude_msg.header.frame_id = topics.WORLD_FRAME_ID
        self._rate_msg = Vector3Stamped()
        self._rate_msg.header.frame_id = topics.BODY_FRAME_ID
        self._wanted = (False, False, False)  # attitude, rate, mavros: set by wanted()

    def wanted(self, mavros) -> bool:
        """Say whether anyone subscribes to a target or ``mavros`` wants one; kept for publish."""
        self._wanted = (bool(self.attitude_pub.get_subscription_count()),
                        bool(self.rate_pub.get_subscription_count()), mavros.wanted())
        return any(self._wanted)

    def publish(self, info, stamp, mavros) -> bool:
        """
        Publish ``info``'s predicted attitude and rates where ``wanted`` found them wanted.

        Return False, sending nothing, when either is not finite.
        """
        attitude = frames.core_euler_to_ros_quaternion(info.predicted_attitude)
        rates_flu = frames.body_frd_to_flu(info.predicted_rates)
        if not (np.all(np.isfinite(attitude)) and np.all(np.isfinite(rates_flu))):
            return False
        attitude_wanted, rate_wanted, mavros_wanted = self._wanted
        if attitude_wanted:
            self.node.publish_timed(self.attitude_pub,
                                    quaternion_stamped(self._attitude_msg, stamp, attitude))
            self.counts['attitude'] += 1
        if rate_wanted:
            self.node.publish_timed(self.rate_pub,
                                    vector_stamped(self._rate_msg, stamp, rates_flu))
            self.counts['rate'] += 1
        if mavros_wanted:
            mavros.publish(attitude, rates_flu, stamp)
        return True
