"""
The controller node's delay compensation: the state predicted to when its torque acts.

A torque-level controller gets the state predicted through the core's model
(``flmpc_ros.core.delay``) over its age plus ``actuation_delay_s``, with the torques
sent since the state was measured (``record`` keeps them). A controller of the
autopilot's plant (``flmpc_rate``, which has ``set_timing``) predicts itself: it gets
the state's age and the link's latency instead (docs/controller.md#delay-compensation).
"""

from collections import deque
import math

from flmpc_ros.core.delay import predict_state_through, torques_in_effect
from flmpc_ros.ros.messages import NS_PER_S
import numpy as np
from rclpy.time import Time

COMMAND_HISTORY = 256  # torques kept for delay compensation (a 0.1 s window at 1 kHz fits)


class DelayCompensation:
    """
    What the node's step sees of the state: as measured, or predicted to when it acts.

    ``node`` provides its clock, logger, ``_option(name)``, ``_settings``, ``_quad``,
    ``_controller``, ``_autopilot`` (the link's latency) and ``_stats`` (which records
    the interval and the predictions skipped).
    """

    def __init__(self, node):
        self.node = node
        self.commands = deque(maxlen=COMMAND_HISTORY)  # (node clock ns, torque FRD) sent

    def record(self, now_ns: int, torque_frd: np.ndarray) -> None:
        """Remember a torque sent at ``now_ns`` (safe zeros too): it acts over the delay."""
        if self.commands and now_ns < self.commands[-1][0]:
            self.commands.clear()  # the clock jumped back (a sim reset): the times are void
        self.commands.append((now_ns, torque_frd))

    def clear(self) -> None:
        """Forget the torques sent: none of them acts any more."""
        self.commands.clear()

    def state_for_step(self, state) -> np.ndarray:
        """Return the state predicted to when this step's torque acts (lockstep: as is)."""
        node = self.node
        if not node._option('delay_compensation'):
            return state.value
        measured = Time.from_msg(state.stamp, clock_type=node.get_clock().clock_type)
        if measured.nanoseconds == 0:  # unstamped: the receive time is the best we know
            measured = state.received
        now = node.get_clock().now()  # read again: the prediction runs to when it acts
        if hasattr(node._controller, 'set_timing'):  # the autopilot plant's controllers
            return self._time_autopilot_step(state, measured, now)
        delay = node._option('actuation_delay_s')
        horizon = (now - measured).nanoseconds * 1e-9 + delay
        horizon = min(horizon, node._option('state_timeout_s') + delay)
        node._stats.last_compensation_s = horizon
        # the torques sent since the state was measured, each from when it acts
        schedule = torques_in_effect(self.commands, measured.nanoseconds,
                                     int(round(delay * NS_PER_S)))
        try:  # plain float math: an overflow raises, a nan or inf can still come out
            predicted = predict_state_through(node._quad, state.value, schedule, horizon)
        except (ValueError, OverflowError):  # math.sin(inf) and the like
            predicted = None
        if predicted is None or not all(map(math.isfinite, predicted.tolist())):
            # a finite state far outside the model's range (say 1e300 rad/s) has no
            # prediction; the controller itself answers such a state with its fallback
            node._stats.compensation_skipped += 1
            node.get_logger().warning(
                'delay compensation skipped: the state cannot be predicted '
                f'(rates {state.value[3:].tolist()} rad/s)', throttle_duration_sec=1.0)
            return state.value
        return predicted

    def _time_autopilot_step(self, state, measured: Time, now: Time) -> np.ndarray:
        """
        Tell a controller of the autopilot's plant how old the state is and the link's delay.

        It predicts through the autopilot's rate loop itself (flmpc_rate). The bridge
        stamps the autopilot's attitude when it arrives, so the state is older than its
        stamp by the downlink's latency; the command then takes the uplink's latency to
        act. Both are the bridge's measured one-way latency, or the controller's
        ``link_delay_s`` until the bridge reports one.
        """
        node = self.node
        latency = node._autopilot.link_latency_s
        age = (now - measured).nanoseconds * 1e-9 + (latency or 0.0)
        age = min(age, node._option('state_timeout_s') + (latency or 0.0))
        node._controller.set_timing(age, latency, now_s=now.nanoseconds * 1e-9)
        node._stats.last_compensation_s = age + (
            latency if latency is not None else node._settings['link_delay_s'])
        return state.value
