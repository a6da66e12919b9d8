"""
What both bridges do with the controller's outputs, without MAVLink or px4_msgs.

``mavlink_bridge`` and ``px4_dds_bridge`` take the same inputs from the controller and
follow the same rule: while every setpoint the stream needs is fresher than the timeout,
the stream runs; otherwise nothing goes out, so the autopilot's own offboard-loss
failsafe acts instead of a stale command being repeated. Written once here:

- ``Stamped``, ``SetpointCache(needed, timeout, thrust)``: the latest outputs, when each
  was written, why the stream cannot run (``stale_reason``), the oldest one's age and
  the controller -> bridge hop of each;
- ``ThrustInput``, ``scale_thrust``: the thrust from a parameter or ``command/thrust``,
  scaled and clamped to [0, 1];
- ``RateMeter``: counts turned into rates per diagnostics period;
- ``SetpointInputs``: the mixin both nodes share: rejecting (and counting) a bad
  setpoint, the thrust callback, the clamped-thrust count, the setpoint keys of the
  diagnostics and the report itself.

- ``StreamGate``, ``GatedStream``: the one rule both bridges stream by: a fresh vehicle
  state from the autopilot, the controller's ``controller/status`` saying it controls on
  a fresh state, and fresh setpoints; otherwise nothing goes out, and why is counted.
"""

from collections import deque
from dataclasses import dataclass
import math
import time
from typing import Dict, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.core.config import ParamSpec
from flmpc_ros.ros import controller_status, lifecycle, topics
from flmpc_ros.ros.choices import THRUST_SOURCES
from flmpc_ros.ros.messages import produced_monotonic
import numpy as np
from std_msgs.msg import Float32

DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
HOP_WINDOW = 1000            # setpoints in the controller -> bridge hop statistics
THRUST_MIN = 0.0
THRUST_MAX = 1.0
SETPOINT_TIMEOUT_SPEC = ParamSpec('setpoint_timeout', 'float', 's',
                                  'older controller setpoints stop the stream', 0.0, 10.0,
                                  low_open=True)
# the thrust input both bridges take: a parameter, or command/thrust (stale: no stream)
THRUST_SOURCE_SPEC = ParamSpec('thrust_source', 'str', '-',
                               'parameter: hover_thrust; topic: command/thrust (stale: no '
                               'stream)', choices=THRUST_SOURCES)
STALE_REASONS = {'attitude': 'attitude setpoint stale', 'rates': 'rate setpoint stale',
                 'torque': 'torque setpoint stale', 'thrust': 'thrust stale'}
SETPOINT_NAMES = tuple(STALE_REASONS)


def scale_thrust(raw: float, scaling: float) -> Tuple[float, bool]:
    """
    Scale a thrust command and clamp it to [0, 1].

    Returns (thrust, clamped); raises ValueError when the scaled value is not finite.
    """
    value = float(raw) * float(scaling)
    if not np.isfinite(value):
        raise ValueError(f'thrust {raw!r} x scaling {scaling!r} is not finite')
    clamped = min(max(value, THRUST_MIN), THRUST_MAX)
    return clamped, clamped != value


@dataclass(frozen=True)
class ThrustInput:
    """Where the thrust comes from: ``command/thrust`` or a fixed hover thrust, and its scale."""

    from_topic: bool
    hover_thrust: float
    scaling: float = 1.0


@dataclass
class Stamped:
    """A validated value and the monotonic time it was written (a setpoint) or arrived."""

    value: object
    received: float


class SetpointCache:
    """
    The controller's latest outputs and whether they may still be streamed.

    ``needed``: the outputs the stream needs, in the order ``stale_reason`` checks them
    (some of 'attitude', 'rates', 'torque'); the thrust is needed too when it comes from
    the topic. A value is fresh while 0 <= now - written <= ``timeout``.
    """

    def __init__(self, needed: Sequence[str], timeout: float, thrust: ThrustInput):
        unknown = set(needed) - set(SETPOINT_NAMES)
        if unknown:
            raise ValueError(f'unknown setpoints {sorted(unknown)}; known: {SETPOINT_NAMES}')
        self.needed = tuple(needed) + (('thrust',) if thrust.from_topic else ())
        self.timeout = timeout
        self.thrust_input = thrust
        self.attitude: Optional[Stamped] = None
        self.rates: Optional[Stamped] = None
        self.torque: Optional[Stamped] = None
        self.thrust: Optional[Stamped] = None
        self.stale_on_arrival = 0
        # the controller -> bridge hop of each setpoint (ms, receipt - source timestamp):
        # a part of what the controller's actuation_delay_s stands for
        self.hops_ms = deque(maxlen=HOP_WINDOW)

    @property
    def thrust_from_topic(self) -> bool:
        """Say whether the thrust is ``command/thrust`` (else the hover thrust)."""
        return self.thrust_input.from_topic

    def arrival(self, value, info) -> Stamped:
        """
        Stamp a setpoint with when its writer wrote it (``messages.produced_monotonic``).

        One older than the timeout on arrival is counted: a delivery held back, or a
        writer whose clock is behind this machine's.
        """
        item = Stamped(value, produced_monotonic(info))
        if time.monotonic() - item.received > self.timeout:
            self.stale_on_arrival += 1
        received, source = (info.get('received_timestamp'), info.get('source_timestamp')) \
            if info else (None, None)
        if received and source:
            self.hops_ms.append((received - source) * 1e-6)
        return item

    def hop_summary(self) -> dict:
        """p50 and p99 of the controller -> bridge hop (ms), 'none' before a setpoint."""
        if not self.hops_ms:
            return {'setpoint_hop_ms_p50': 'none', 'setpoint_hop_ms_p99': 'none'}
        p50, p99 = np.percentile(np.asarray(self.hops_ms), (50, 99))
        return {'setpoint_hop_ms_p50': f'{p50:.3f}', 'setpoint_hop_ms_p99': f'{p99:.3f}'}

    def _fresh(self, item: Optional[Stamped], now: float) -> bool:
        return item is not None and 0.0 <= now - item.received <= self.timeout

    def age(self, now: float) -> float:
        """Age of the oldest setpoint the stream needs (inf if one never came)."""
        items = [getattr(self, name) for name in self.needed]
        if any(item is None for item in items):
            return math.inf
        return max((now - item.received for item in items), default=0.0)

    def stale_reason(self, now: float) -> str:
        """Why nothing can be sent now ('' if it can)."""
        for name in self.needed:
            if not self._fresh(getattr(self, name), now):
                return STALE_REASONS[name]
        return ''

    def thrust_command(self) -> Tuple[float, bool]:
        """(thrust in [0, 1], clamped?) from the topic or hover_thrust, scaled."""
        thrust = self.thrust_input
        raw = self.thrust.value if thrust.from_topic else thrust.hover_thrust
        return scale_thrust(raw, thrust.scaling)


class RateMeter:
    """Counts events by name and turns the counts into rates over each interval."""

    def __init__(self, now: float):
        self._counts: Dict[str, int] = {}
        self._since = now

    def count(self, name: str) -> None:
        self._counts[name] = self._counts.get(name, 0) + 1

    def take_rates(self, now: float) -> Dict[str, float]:
        """Rates (1/s) since the last call, and start a new interval."""
        elapsed = max(now - self._since, 1e-9)
        rates = {name: n / elapsed for name, n in sorted(self._counts.items())}
        self._counts = {}
        self._since = now
        return rates


def prefixed_rates(prefix: str, rates: dict) -> dict:
    """Return rates as diagnostic values ``<prefix>.<name>`` (1/s, one decimal)."""
    return {f'{prefix}.{name}': f'{rate:.1f}' for name, rate in rates.items()}


class SetpointInputs:
    """
    The part of a bridge node that takes the controller's outputs; mix in before Node.

    The node provides ``setpoints`` (a ``SetpointCache``), ``counts`` (a dict with
    'rejected_setpoints' and 'thrust_clamped') and ``diagnostics_pub``.
    """

    def _reject_setpoint(self, what: str, error: ValueError) -> None:
        self.counts['rejected_setpoints'] += 1
        self.get_logger().warning(f'rejected {what}: {error}',
                                  throttle_duration_sec=WARN_THROTTLE_S)

    # Two parameters: rclpy passes the message info, whose source timestamp ages a setpoint.
    def _on_thrust(self, msg: Float32, info) -> None:
        if not math.isfinite(msg.data):
            self._reject_setpoint('thrust', ValueError(f'thrust {msg.data!r} is not finite'))
            return
        self.setpoints.thrust = self.setpoints.arrival(float(msg.data), info)

    def _thrust_command(self) -> float:
        """Return the thrust to send, counting (and logging) a clamp; ValueError if not finite."""
        thrust, clamped = self.setpoints.thrust_command()
        if clamped:
            self.counts['thrust_clamped'] += 1
            self.get_logger().warning(f'thrust clamped to {thrust:g} (range [0, 1])',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        return thrust

    def _not_sent(self, error: ValueError) -> None:
        """Count and log a setpoint that was not sent: never a non-finite or invalid value."""
        self.counts['not_sent_invalid'] += 1
        self.get_logger().error(f'setpoint not sent: {error}',
                                throttle_duration_sec=WARN_THROTTLE_S)

    def _setpoint_values(self, now: float) -> dict:
        """Return the diagnostics keys of the setpoints (age, stale on arrival, hop)."""
        return {'setpoint_age_s': f'{self.setpoints.age(now):.3f}',
                'setpoints_stale_on_arrival': self.setpoints.stale_on_arrival,
                **self.setpoints.hop_summary()}

    def _publish_report(self, name: str, hardware_id: str, level_and_message, values: dict):
        """Publish one DiagnosticStatus ``<node name>: <name>`` on /diagnostics."""
        level, message = level_and_message
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: {name}',
                                  message=message, hardware_id=hardware_id)
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        report = DiagnosticArray(status=[status])
        report.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(report)


# ----- the one rule both bridges stream by -------------------------------------------------

STREAM_CAUSES = ('no_state', 'state_stale', 'controller_stale', 'setpoints_stale')
# the controller's status is older than this many of its periods at the least before it
# counts as stale: a dead controller's setpoints go stale at setpoint_timeout anyway
STATUS_PERIODS = 4


class StreamGate:
    """
    Whether a bridge may stream to the autopilot now, and why not.

    Both bridges send their offboard heartbeat and setpoints only while all of these hold,
    and otherwise nothing at all, so the autopilot's own offboard-loss failsafe acts:

    - a vehicle state from the autopilot (the bridge's own input) within ``state_timeout``;
    - the controller's ``controller/status`` within ``status_timeout``, saying it controls
      on a fresh state (the watchdog's zero torque is not a setpoint: zero torque in
      offboard is a free fall at hover thrust);
    - every setpoint the stream needs (``SetpointCache.stale_reason``).

    ``check`` returns (cause, text): cause one of STREAM_CAUSES, or '' to stream. It counts
    each period not streamed per cause (``counts``) and says when the cause changed, so
    the node warns once per change rather than every period.
    """

    def __init__(self, state_timeout: float, status_timeout: float):
        self.state_timeout = float(state_timeout)
        self.status_timeout = status_timeout
        self.counts = dict.fromkeys(STREAM_CAUSES, 0)
        self.cause = None          # of the last check; None before any
        self.status: Optional[Stamped] = None   # the controller's latest ControllerStatus

    @property
    def status_timeout(self) -> float:
        """How old controller/status may be: the timeout given, and STATUS_PERIODS at least."""
        return self._status_timeout

    @status_timeout.setter
    def status_timeout(self, seconds: float) -> None:
        self._status_timeout = max(float(seconds),
                                   STATUS_PERIODS * topics.CONTROLLER_STATUS_PERIOD_S)

    def reason(self, now: float, state_age: float, setpoints: 'SetpointCache'):
        """Return (cause, text) for now, without counting; ('', '') when it may stream."""
        if math.isinf(state_age):
            return 'no_state', 'no vehicle state from the autopilot'
        if not 0.0 <= state_age <= self.state_timeout:
            return 'state_stale', (f'vehicle state stale ({state_age:.3f} s > '
                                   f'{self.state_timeout:g} s)')
        status = self.status
        if status is None:
            return 'controller_stale', 'no controller/status from the controller'
        status_age = now - status.received
        if not 0.0 <= status_age <= self.status_timeout:
            return 'controller_stale', (f'controller/status stale ({status_age:.3f} s > '
                                        f'{self.status_timeout:g} s)')
        said = status.value.reason()
        if said:
            return 'controller_stale', said
        stale = setpoints.stale_reason(now)
        if stale:
            return 'setpoints_stale', stale
        return '', ''

    def check(self, now: float, state_age: float, setpoints: 'SetpointCache'):
        """Return (cause, text, changed): ``reason`` counted, and whether the cause changed."""
        cause, text = self.reason(now, state_age, setpoints)
        if cause:
            self.counts[cause] += 1
        changed = cause != self.cause
        self.cause = cause
        return cause, text, changed

    def diagnostic_values(self) -> dict:
        """Return the counts as diagnostics keys ``not_streamed.<cause>`` (periods)."""
        return {f'not_streamed.{cause}': count for cause, count in self.counts.items()}


class GatedStream:
    """
    The stream gate's part of a bridge node; mix in with ``SetpointInputs`` before Node.

    The node provides ``gate`` (a ``StreamGate``), ``setpoints``, ``counts`` (with
    'rejected_controller_status') and subscribes ``controller/status`` to
    ``_on_controller_status``. Managed, the stream runs only while the node is active:
    ``ACTIVE_SAYS`` is what activating logs, and ``_after_activate`` /
    ``_after_deactivate`` are each bridge's own part of those transitions.
    """

    ACTIVE_SAYS = 'streaming while the setpoints are fresh'

    def on_activate(self, state):
        result = super().on_activate(state)  # the publishers first
        if result == lifecycle.SUCCESS:
            self.active = True
            self._after_activate()
            self.get_logger().info(f'activated: {self.ACTIVE_SAYS}')
        return result

    def on_deactivate(self, state):
        """Stop the stream at once: the autopilot's own offboard-loss failsafe takes over."""
        self._stop_stream()
        self._after_deactivate()
        self.get_logger().info('deactivated: stream stopped')
        return super().on_deactivate(state)

    def _subscribe_thrust_and_status(self) -> None:
        """Subscribe command/thrust (thrust_source topic) and controller/status, in that order."""
        if self.settings['thrust_source'] == 'topic':
            self._subscription(Float32, topics.THRUST_COMMAND, self._on_thrust,
                               topics.qos(topics.THRUST_COMMAND))
        self._subscription(DiagnosticStatus, topics.CONTROLLER_STATUS,
                           self._on_controller_status, topics.qos(topics.CONTROLLER_STATUS))

    def _after_activate(self) -> None:
        """Do the bridge's own part of activating (nothing by default)."""

    def _after_deactivate(self) -> None:
        """Do the bridge's own part of deactivating (nothing by default)."""

    def _stop_stream(self) -> None:
        self.active = False
        self.streaming = False
        self.not_streaming_reason = 'inactive (lifecycle)'

    # Two parameters: the source timestamp ages the status, as it does a setpoint.
    def _on_controller_status(self, msg, info) -> None:
        try:
            said = controller_status.from_message(msg)
        except ValueError as error:
            self.counts['rejected_controller_status'] += 1
            self.get_logger().warning(f'rejected controller/status: {error}',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return
        self.gate.status = Stamped(said, produced_monotonic(info))

    def _gate_blocker(self, now: float, state_age: float) -> str:
        """Check the gate (counted); warn when the stream stops, say when it runs again."""
        cause, text, changed = self.gate.check(now, state_age, self.setpoints)
        if changed and cause:
            self.get_logger().warning(f'stream to the autopilot stopped: {text}')
        elif changed:
            self.get_logger().info('stream to the autopilot running')
        return text
