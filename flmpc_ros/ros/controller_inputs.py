"""
The controller node's inputs: the state and the setpoint, from messages to core numbers.

``StateInput`` subscribes to ``state/imu`` (or ``state/attitude`` + ``state/rates``),
refuses and counts what cannot be a state (unset Imu fields, non-finite numbers, bad
quaternions, stamps older than ``state_timeout_s``), converts the rest through
``frames`` and hands each complete state to the node. ``SetpointInput`` does the same
for ``setpoint/euler`` (or ``setpoint/attitude``). ``AutopilotInputs`` holds what a
bridge says: ``autopilot/link_latency`` and ``autopilot/engaged``. None of them steps the
controller: the node decides what a state triggers.
"""

from dataclasses import dataclass
import math
import time
from typing import Callable, Optional

from builtin_interfaces.msg import Time as TimeMsg
from flmpc_ros.ros import frames, topics, watchdog
from flmpc_ros.ros.messages import quaternion_xyzw, receipt_ns, stamp_ns, vector_xyz
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
import numpy as np
from rclpy.time import Time
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float32

LINK_LATENCY_MAX_S = 1.0  # a longer one-way latency is a wrong estimate, not a link


@dataclass
class Latest:
    """A converted input with the header stamp it carried and when it arrived."""

    value: np.ndarray
    stamp: TimeMsg
    received: Time
    receipt_ns: int = 0  # middleware receipt, system clock (latency statistics)
    answered: bool = False  # a torque for it went out (timer mode may answer it again)


def rejection_kind(numbers) -> str:
    """Name why ``frames`` refused ``numbers``: it raises only for these two."""
    return 'non_finite' if not np.all(np.isfinite(numbers)) else 'bad_quaternion'


def _newer(a: TimeMsg, b: TimeMsg) -> TimeMsg:
    return a if stamp_ns(a) >= stamp_ns(b) else b


def _older(a: Time, b: Time) -> Time:
    return a if a.nanoseconds <= b.nanoseconds else b


class StateInput:
    """
    The latest state of the vehicle, from its messages, with refused ones counted.

    ``timeout_s()`` is the node's ``state_timeout_s``;
    ``reject(source, error, numbers=None, kind=None)`` counts and logs a refusal;
    ``on_state(state, complete, now)`` receives each accepted state (``complete``: both
    halves of a split state are new since the last one); ``on_converted(started_ns)``
    times the conversion of an Imu.
    """

    def __init__(self, node, timeout_s: Callable, reject: Callable, on_state: Callable,
                 on_converted: Callable):
        self.node = node
        self._timeout = timeout_s
        self._reject = reject
        self._on_state = on_state
        self._on_converted = on_converted
        self.state: Optional[Latest] = None
        self._subscriptions = []
        self._parts, self._fresh_parts = {}, set()

    def subscribe(self, state_input: str, reliable: bool) -> None:
        """(Re)create the subscriptions of ``state_input`` ('imu' or 'split')."""
        self.destroy()
        if state_input == 'imu':
            wanted = ((Imu, topics.STATE_IMU, self._on_imu),)
        else:
            wanted = ((QuaternionStamped, topics.STATE_ATTITUDE, self._on_attitude),
                      (Vector3Stamped, topics.STATE_RATES, self._on_rates))
        self._subscriptions = [
            self.node.create_subscription(msg_type, topic, callback,
                                          topics.qos(topic, reliable_state=reliable))
            for msg_type, topic, callback in wanted]

    def destroy(self) -> None:
        """Destroy the subscriptions; forget half a split state."""
        for subscription in self._subscriptions:
            self.node.destroy_subscription(subscription)
        self._subscriptions = []
        self._parts, self._fresh_parts = {}, set()

    def forget(self) -> None:
        """Drop the latest state too (a tear-down)."""
        self.destroy()
        self.state = None

    def age(self, now: Time) -> float:
        """Return how old the state is: its receive age or, if older, its stamp's."""
        if self.state is None:
            return float('inf')
        return watchdog.state_age_s(stamp_ns(self.state.stamp),
                                    self.state.received.nanoseconds, now.nanoseconds)

    def _stamp_is_stale(self, stamp: TimeMsg, now: Time) -> bool:
        """Reject (and count) a state message whose stamp is older than the timeout."""
        stamped_ns = stamp_ns(stamp)
        now_ns = now.nanoseconds
        if not watchdog.stamp_is_stale(stamped_ns, now_ns, self._timeout()):
            return False
        age = watchdog.stamp_age_s(stamped_ns, now_ns)
        self._reject('state', f'header stamp {age:.3f} s old (state_timeout_s '
                     f'{self._timeout()} s)', kind='stale_stamp')
        return True

    def _on_imu(self, msg: Imu, info) -> None:
        started = time.perf_counter_ns()
        # sensor_msgs/Imu: covariance[0] = -1 means the field holds no estimate
        if msg.orientation_covariance[0] == -1.0 or msg.angular_velocity_covariance[0] == -1.0:
            self._reject('state', 'Imu without orientation or angular velocity',
                         kind='missing_field')
            return
        now = self.node.get_clock().now()  # the cycle's one reading of the node clock
        if self._stamp_is_stale(msg.header.stamp, now):
            return
        q, rates = quaternion_xyzw(msg.orientation), vector_xyz(msg.angular_velocity)
        try:
            state = frames.ros_imu_to_core_state(q, rates)
        except ValueError as error:
            self._reject('state', error, q + rates)
            return
        latest = Latest(state, msg.header.stamp, now, receipt_ns(info))
        self._on_converted(started)
        self._accept(latest, True, now)

    def _on_attitude(self, msg: QuaternionStamped, info) -> None:
        now = self.node.get_clock().now()
        if self._stamp_is_stale(msg.header.stamp, now):
            return
        q = quaternion_xyzw(msg.quaternion)
        try:
            euler = frames.ros_quaternion_to_core_euler(q)
        except ValueError as error:
            self._reject('state', error, q)
            return
        self._accept_part('attitude', Latest(euler, msg.header.stamp, now,
                                             receipt_ns(info)), now)

    def _on_rates(self, msg: Vector3Stamped, info) -> None:
        now = self.node.get_clock().now()
        if self._stamp_is_stale(msg.header.stamp, now):
            return
        rates = vector_xyz(msg.vector)
        try:
            rates_frd = frames.body_flu_to_frd(frames.checked_vector(rates, 'angular velocity'))
        except ValueError as error:
            self._reject('state', error, rates)
            return
        self._accept_part('rates', Latest(rates_frd, msg.header.stamp, now,
                                          receipt_ns(info)), now)

    def _accept_part(self, name: str, part: Latest, now: Time) -> None:
        """Combine the split attitude and rates into one state once both have arrived."""
        self._parts[name] = part
        self._fresh_parts.add(name)
        if len(self._parts) < 2:
            return
        attitude, rates = self._parts['attitude'], self._parts['rates']
        # the older part decides staleness; the newer stamp names the state it completes
        state = Latest(np.concatenate((attitude.value, rates.value)),
                       _newer(attitude.stamp, rates.stamp),
                       _older(attitude.received, rates.received), part.receipt_ns)
        complete = len(self._fresh_parts) == 2
        if complete:
            self._fresh_parts.clear()
        self._accept(state, complete, now)

    def _accept(self, state: Latest, complete: bool, now: Time) -> None:
        self.state = state
        self._on_state(state, complete, now)


class SetpointInput:
    """The attitude reference: the setpoint's, or level at the first state's yaw before one."""

    def __init__(self, node, reject: Callable):
        self.node = node
        self._reject = reject
        self.reference = None
        self.source = 'none'
        self._subscription = None
        self._converted = (None, None)  # (REP 103 rpy, core Euler) last converted

    def subscribe(self, setpoint_input: str) -> None:
        """(Re)create the subscription of ``setpoint_input`` ('euler' or 'quaternion')."""
        self.destroy()
        if setpoint_input == 'euler':
            msg_type, topic, callback = (
                Vector3Stamped, topics.SETPOINT_EULER, self._on_euler)
        else:
            msg_type, topic, callback = (
                QuaternionStamped, topics.SETPOINT_ATTITUDE, self._on_quaternion)
        self._subscription = self.node.create_subscription(
            msg_type, topic, callback, topics.qos(topic))

    def destroy(self) -> None:
        """Destroy the subscription."""
        if self._subscription is not None:
            self.node.destroy_subscription(self._subscription)
        self._subscription = None

    def hold_level(self, state: np.ndarray) -> None:
        """Before any setpoint, hold the vehicle level at the yaw of ``state``."""
        if self.reference is None:
            self.reference = np.array([0.0, 0.0, state[2]])
            self.source = 'hold level at first yaw'

    def _on_euler(self, msg: Vector3Stamped) -> None:
        rpy = vector_xyz(msg.vector)
        if rpy == self._converted[0]:  # a setpoint stream mostly repeats itself, and the
            self._set(self._converted[1])  # conversion is the costly part of this callback
            return
        try:
            euler = frames.ros_rpy_to_core_euler(rpy)
        except ValueError as error:
            self._reject('setpoint', error, rpy)
            return
        self._converted = (rpy, euler)
        self._set(euler)

    def _on_quaternion(self, msg: QuaternionStamped) -> None:
        q = quaternion_xyzw(msg.quaternion)
        try:
            self._set(frames.ros_quaternion_to_core_euler(q))
        except ValueError as error:
            self._reject('setpoint', error, q)

    def _set(self, euler) -> None:
        self.reference = euler
        self.source = 'setpoint'


class AutopilotInputs:
    """What a bridge tells the controller: the link's latency and whether PX4 flies it."""

    def __init__(self, node, reject: Callable):
        self.node = node
        self._reject = reject
        self.link_latency_s = None  # the bridge's measured one-way latency (flmpc_rate)
        self.engaged: Optional[bool] = None  # autopilot/engaged; None: nobody says
        self._subscriptions = []

    def subscribe(self) -> None:
        """Create the two subscriptions."""
        self._subscriptions = [
            self.node.create_subscription(msg_type, topic, callback, topics.qos(topic))
            for msg_type, topic, callback in (
                (Float32, topics.AUTOPILOT_LINK_LATENCY, self._on_link_latency),
                (Bool, topics.AUTOPILOT_ENGAGED, self._on_engaged))]

    def destroy(self) -> None:
        """Destroy them; nobody says whether the autopilot is engaged any more."""
        for subscription in self._subscriptions:
            self.node.destroy_subscription(subscription)
        self._subscriptions, self.engaged = [], None

    def _on_link_latency(self, msg: Float32) -> None:
        # the MAVLink bridge's TIMESYNC estimate; a controller of the autopilot's plant
        # predicts over it (set_timing), others ignore it
        latency = float(msg.data)
        if not math.isfinite(latency) or not 0.0 <= latency <= LINK_LATENCY_MAX_S:
            self._reject('link_latency', f'{latency!r} s is not a latency',
                         kind='out_of_range')
            return
        self.link_latency_s = latency

    def _on_engaged(self, msg: Bool) -> None:
        engaged = bool(msg.data)
        if engaged != self.engaged:
            self.node.get_logger().info('the autopilot flies this output: control starts'
                                        if engaged else 'the autopilot does not fly this '
                                        'output: zero torque, each step afresh')
        self.engaged = engaged
