"""
The attitude controller node: state and setpoint in, body torque out.

A thin adapter around ``flmpc_ros.core.controllers``: every frame conversion is
``flmpc_ros.ros.frames``, every topic name and QoS is ``flmpc_ros.ros.topics``, every
controller parameter is ``flmpc_ros.core.config.CONTROLLER_SCHEMA``. No control math
lives here.

Behaviour in brief:

- Before the first setpoint the node holds the vehicle level at the yaw of the
  first state it receives (reference (0, 0, psi_first)).
- Each step uses the latest state only. No state, or a state older than
  ``state_timeout_s`` on the node clock, gives zero torque (the safe output)
  and an ERROR diagnostic; control resumes by itself when state returns. A state's
  age is the older of its receive time and its header stamp (unless unstamped,
  stamp 0): a message that arrives late (a DDS backlog, a starved process) is not
  fresh. A message whose stamp is already older than ``state_timeout_s`` is
  rejected and counted (``state_stale_stamp``) and the last good state kept; a stamp
  ahead of the node clock (clock skew) is accepted.
- The torque command carries the header stamp of the state it answers, so a
  lockstep simulator can match command to state; safe outputs sent because the
  state is stale carry the node clock's time instead.
- The torque is published first, then the attitude and rate targets: every
  ``target_divisor``-th step, and each only while some node subscribes to it (a target
  nobody reads would cost the loop its build and publish every cycle). The latency
  in the diagnostics runs from the middleware's receipt of the state message to the
  return of the torque publish, on the system clock (in timer mode it includes the
  wait for the tick). It is taken once per state: a timer step on a state already
  answered (the state stream slower than the loop, or stopped) counts in
  ``states_reused`` instead, or its age would pass for latency.
- While ``autopilot/engaged`` (from either bridge) says the autopilot does not fly the
  controller's output (not armed in its offboard mode), each step starts afresh and its torque
  goes out as zero: an incremental MPC would otherwise build its increments on torques
  nobody applied, and PX4 would get a wound-up torque the moment offboard begins. So PX4
  takes over with zero torque, which is what the controller's memory (at rest) and its
  delay compensation assume, however late the engagement is heard. The attitude and rate
  targets of the fresh step still go out. Nobody publishing the topic (sim_node, MAVROS)
  counts as engaged.
- Malformed inputs are dropped and counted per reason; nothing non-finite is
  ever published.
- ``managed: true`` makes it a lifecycle node (``flmpc_ros.ros.lifecycle``): it starts
  unconfigured; configure builds the controller and warms it on a hover state; only
  while active does it step and publish (lifecycle publishers drop the rest); activate
  starts the loop afresh; deactivate sends zero torque and stops the loop at once; a
  failed transition ends in unconfigured. ``managed: false`` (the default) starts active,
  with no lifecycle services.
- Parameter changes are validated as a whole set and applied without restart
  (the controller is rebuilt, subscriptions and timers recreated as needed).
  ROS's SetParameters service applies its parameters one at a time; change
  coupled ones (prediction_horizon with control_horizon, torque_min with
  torque_max) with SetParametersAtomically.
"""

import argparse
from collections import Counter, deque
from dataclasses import dataclass
import math
import sys
import time
from typing import Optional

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.core.config import (
    CONTROLLER_SCHEMA, load_controller_settings, load_node_defaults, load_quadrotor_settings,
    ParamSpec, quadrotor_params, QUADROTOR_SCHEMA, Settings)
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.delay import predict_state_through, torques_in_effect
from flmpc_ros.ros import frames, lifecycle, topics, watchdog
from flmpc_ros.ros.messages import NS_PER_S, quaternion_xyzw, receipt_ns, stamp_ns, vector_xyz
from flmpc_ros.ros.node_runner import run_node, settle_garbage_collector
from flmpc_ros.ros.params import constraint_text, declare_schema, schema_changes
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float32

NODE_NAME = 'controller'
LINK_LATENCY_MAX_S = 1.0  # a longer one-way latency is a wrong estimate, not a link
ZERO_TORQUE = np.zeros(3)  # FRD, N*m: the safe output, and the output while not engaged
ZERO_TORQUE.setflags(write=False)
COMMAND_HISTORY = 256  # torques kept for delay compensation (a 0.1 s window at 1 kHz fits)
# the pieces of one control cycle the diagnostics time (cycle_us.<piece>; the bench adds
# the process's CPU per cycle, and the rest is the executor's and the middleware's)
CYCLE_PIECES = ('convert', 'compensation', 'step', 'publish_torque', 'publish_targets')
WARM_UP_STEPS = 20  # configure's steps on a hover state: solver set-up and compiled kernels
WARM_UP_REFERENCE = (0.1, -0.1, 0.2)  # rad: a step the bounds act on, so every path runs

NODE_SCHEMA = (
    ParamSpec('state_input', 'str', '-',
              'imu: sensor_msgs/Imu on state/imu; split: QuaternionStamped on '
              'state/attitude plus Vector3Stamped on state/rates',
              choices=('imu', 'split')),
    ParamSpec('setpoint_input', 'str', '-',
              'euler: Vector3Stamped REP 103 roll, pitch, yaw on setpoint/euler; '
              'quaternion: QuaternionStamped on setpoint/attitude',
              choices=('euler', 'quaternion')),
    ParamSpec('loop_mode', 'str', '-',
              'timer: one step every ts on the node clock; per_state: one step per '
              'state message (lockstep simulation)',
              choices=('timer', 'per_state')),
    ParamSpec('state_timeout_s', 'float', 's',
              'a state older than this gives zero torque and an ERROR diagnostic',
              0.0, 10.0, low_open=True),
    ParamSpec('reliable_state', 'bool', '-',
              'reliable QoS on the state topics (lockstep); false: sensor-data QoS'),
    ParamSpec('diagnostics_period_s', 'float', 's', 'period of the /diagnostics report',
              0.0, 60.0, low_open=True),
    ParamSpec('delay_compensation', 'bool', '-',
              'predict the state from its stamp to when the torque acts (model, with the '
              'torques sent since)'),
    ParamSpec('actuation_delay_s', 'float', 's',
              'extra delay after publishing until the torque acts (autopilot, ESCs)',
              0.0, 0.1),
    ParamSpec('estimator_reset', 'bool', '-',
              "setting it true returns the controller's online model estimate "
              '(estimator: rls) to the nominal model'),
    ParamSpec('statistics_window', 'int', 'steps',
              'steps in the rolling step-time and latency statistics; a change restarts them',
              10, 1000000),
    ParamSpec('mavros_output', 'str', '-',
              'also publish the next-step targets as mavros_msgs/AttitudeTarget on '
              'mavros/attitude_target (remap to /mavros/setpoint_raw/attitude) with these '
              'fields; none: not', choices=('none', 'attitude', 'rates', 'attitude_rates')),
    ParamSpec('mavros_thrust_source', 'str', '-',
              "AttitudeTarget's thrust: parameter (mavros_hover_thrust) or topic "
              '(command/thrust, normalized; older than state_timeout_s: nothing is sent)',
              choices=('parameter', 'topic')),
    ParamSpec('mavros_hover_thrust', 'float', '-',
              'normalized thrust of AttitudeTarget when mavros_thrust_source is parameter',
              0.0, 1.0),
    ParamSpec('target_divisor', 'int', 'steps',
              'publish the attitude and rate targets (and AttitudeTarget) every this many '
              'steps; each only while it has a subscriber', 1, 1000),
    ParamSpec('managed', 'bool', '-',
              'a lifecycle node: start unconfigured, publish only while active (read at '
              'start-up only)'),
)
NODE_DEFAULTS = load_node_defaults('controller_node.yaml', '/**/controller', NODE_SCHEMA)


@dataclass
class Latest:
    """A converted input with the header stamp it carried and when it arrived."""

    value: np.ndarray
    stamp: TimeMsg
    received: Time
    receipt_ns: int = 0  # middleware receipt, system clock (latency statistics)
    answered: bool = False  # a torque for it went out (timer mode may answer it again)


class StepStats:
    """Counters and rolling step times and latencies for the diagnostics (no ROS in here)."""

    def __init__(self, window: int):
        self.step_ms = deque(maxlen=window)
        self.latency_ms = deque(maxlen=window)
        self.steps = 0
        self.fallbacks = 0
        self.safe_outputs = 0
        self.controller_errors = 0
        self.non_finite_outputs = 0
        self.rejected = Counter()
        self.last_status = 'no step yet'
        self.last_compensation_s = 0.0
        self.compensation_skipped = 0
        self.publish_stalls = 0          # publish calls that blocked the loop longer than Ts
        self.publish_stall_max_s = 0.0
        self.states_reused = 0           # timer mode: steps on a state answered before
        self.steps_not_engaged = 0       # steps afresh, zero torque: autopilot not engaged
        self.targets_published = Counter()  # 'attitude', 'rate': targets sent (subscribed)
        self.cycle_ns = {piece: deque(maxlen=window) for piece in CYCLE_PIECES}
        self.diagnostics_ns = deque(maxlen=64)  # building and publishing one report

    def record_step(self, info):
        """Count one controller step and its step time."""
        self.steps += 1
        self.fallbacks += int(info.fallback_used)
        self.step_ms.append(1e3 * info.step_time_s)
        self.last_status = info.status

    def record_latency(self, seconds: float):
        """Record one receipt-to-publish latency."""
        self.latency_ms.append(1e3 * seconds)

    def restart_windows(self, window: int):
        """Empty the rolling statistics and give them a new length; counters stay."""
        self.step_ms = deque(maxlen=window)
        self.latency_ms = deque(maxlen=window)
        self.cycle_ns = {piece: deque(maxlen=window) for piece in CYCLE_PIECES}
        self.diagnostics_ns.clear()

    def record_piece(self, piece: str, started_ns: int) -> int:
        """Record the time of one piece of a cycle, begun at ``started_ns``; return now."""
        now = time.perf_counter_ns()
        self.cycle_ns[piece].append(now - started_ns)
        return now

    def cycle_summary(self) -> dict:
        """Mean and p99 (us) of each piece of a cycle over the window, and of a report."""
        values = {}
        for piece, window in (*self.cycle_ns.items(), ('diagnostics', self.diagnostics_ns)):
            if window:
                times = np.asarray(window, dtype=float) * 1e-3
                values[f'cycle_us.{piece}'] = f'{times.mean():.2f}'
                values[f'cycle_us_p99.{piece}'] = f'{np.percentile(times, 99):.2f}'
        return values

    def record_safe(self, reason: str):
        """Count one safe (zero-torque) output."""
        self.safe_outputs += 1
        self.last_status = f'safe output: {reason}'

    def step_summary(self) -> dict:
        """Mean, median, p99 and max step time in ms over the window (nan before any step)."""
        return _summary(self.step_ms)

    def latency_summary(self) -> dict:
        """Mean, median, p99 and max receipt-to-publish latency in ms over the window."""
        return _summary(self.latency_ms)

    def problems(self) -> tuple:
        """Return the counters whose growth makes a report WARN."""
        return (self.fallbacks, self.controller_errors, self.non_finite_outputs,
                sum(self.rejected.values()))


def mavros_attitude_target_type():
    """Return mavros_msgs/AttitudeTarget; ValueError saying where to get it if absent."""
    try:
        from mavros_msgs.msg import AttitudeTarget
    except ImportError as error:
        raise ValueError('mavros_output needs mavros_msgs: a ROS install with MAVROS, or the '
                         'subset scripts/env.sh builds (interfaces/)') from error
    return AttitudeTarget


def _summary(window) -> dict:
    if not window:
        return {key: float('nan') for key in ('mean', 'p50', 'p99', 'max')}
    values = np.fromiter(window, dtype=float)
    p50, p99 = np.percentile(values, [50.0, 99.0])
    return {'mean': values.mean(), 'p50': p50, 'p99': p99, 'max': values.max()}


def _newer(a: TimeMsg, b: TimeMsg) -> TimeMsg:
    return a if Time.from_msg(a).nanoseconds >= Time.from_msg(b).nanoseconds else b


def _older(a: Time, b: Time) -> Time:
    return a if a.nanoseconds <= b.nanoseconds else b


def _diagnostic_text(value) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, (list, tuple, np.ndarray)):
        return '[' + ', '.join(_diagnostic_text(float(v)) for v in value) + ']'
    return str(value)


def _rejection_kind(numbers) -> str:
    # frames raises ValueError only for non-finite numbers or a zero/non-unit quaternion
    return 'non_finite' if not np.all(np.isfinite(numbers)) else 'bad_quaternion'


class ControllerNode(lifecycle.ManagedNode, Node):
    """ROS 2 adapter for one ``AttitudeController``; see the module docstring."""

    def __init__(self, **kwargs):
        Node.__init__(self, NODE_NAME, **kwargs)
        controller_values = declare_schema(
            self, CONTROLLER_SCHEMA, load_controller_settings().raw())
        # the model the controller predicts: config/quadrotor.yaml's names, so that a
        # user's copy of that file, given as a parameter file, is the model it uses
        model_values = declare_schema(self, QUADROTOR_SCHEMA, load_quadrotor_settings().raw())
        node_values = declare_schema(self, NODE_SCHEMA, NODE_DEFAULTS)
        # Validate the start-up values exactly as a runtime change would be.
        self._settings = load_controller_settings(overrides=controller_values)
        self._model_settings = load_quadrotor_settings(overrides=model_values)
        self._node_settings = Settings(NODE_SCHEMA, node_values)
        self._quad = quadrotor_params(self._model_settings)
        self._commands = deque(maxlen=COMMAND_HISTORY)  # (node clock ns, torque FRD) sent
        self._managed = self._option('managed')
        self._active = not self._managed  # unmanaged: active from the start, as always
        self._controller = None  # built on configure (unmanaged: now)
        self._failures_before = 0  # solver failures of controllers replaced at runtime
        self._stats = StepStats(self._option('statistics_window'))
        self._problems_reported = self._stats.problems()
        self._state: Optional[Latest] = None
        self._safe_since: Optional[Time] = None  # when the watchdog last tripped, if it holds
        self._parts = {}  # split input: 'attitude' / 'rates' -> Latest
        self._fresh_parts = set()
        self._reference = None
        self._reference_source = 'none'
        self._pending = None
        self._link_latency_s = None  # the bridge's measured one-way latency (flmpc_rate)
        self._engaged: Optional[bool] = None  # autopilot/engaged; None: nobody says
        self._engaged_sub = None
        self._publishers = []
        self._state_subs, self._setpoint_sub, self._latency_sub = [], None, None
        self._loop_timer = self._diagnostics_timer = None
        self._mavros_pub = self._mavros_thrust_sub = self._mavros_fields = None
        self._mavros_thrust: Optional[Latest] = None  # command/thrust, with mavros_output
        self._mavros_counts = Counter()
        self._setpoint_converted = (None, None)  # (REP 103 rpy, core Euler) last converted
        self._targets_due = 1  # steps until the targets go out again (target_divisor)
        # built once and refilled each cycle: a publish serializes the message at once
        self._torque_msg = WrenchStamped()
        self._torque_msg.header.frame_id = topics.BODY_FRAME_ID
        self._attitude_msg = QuaternionStamped()
        self._attitude_msg.header.frame_id = topics.WORLD_FRAME_ID
        self._rate_msg = Vector3Stamped()
        self._rate_msg.header.frame_id = topics.BODY_FRAME_ID
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        summary = (f"{self._settings['controller_type']} at ts={self._settings['ts']} s, "
                   f"state_input={self._option('state_input')}, "
                   f"loop_mode={self._option('loop_mode')}")
        self.start(self._managed, summary)

    # ----- lifecycle (managed: true; configure, cleanup, error: lifecycle.ManagedNode) --

    def _after_configure(self):
        self._warm_up()

    def on_activate(self, state):
        """Start the loop afresh: the controller's memory is the warm-up's or older."""
        result = super().on_activate(state)  # the publishers first
        if result != lifecycle.SUCCESS:
            return result
        self._controller.reset()
        self._commands.clear()
        self._safe_since = None
        self._active = True
        for timer in (self._loop_timer, self._diagnostics_timer):
            timer.reset()
        self.get_logger().info('activated: control loop running')
        return result

    def on_deactivate(self, state):
        """Stop the loop at once, the safe output (zero torque) the last thing sent."""
        self._publish_safe('deactivated', self.get_clock().now().to_msg())
        self._stop_loop()
        self.get_logger().info('deactivated: zero torque sent, loop stopped')
        return super().on_deactivate(state)

    def on_shutdown(self, state):
        if self._active:
            self._publish_safe('shutdown', self.get_clock().now().to_msg())
        return super().on_shutdown(state)

    def _stop_loop(self):
        self._active = False
        for timer in (self._loop_timer, self._diagnostics_timer):
            if timer is not None:
                timer.cancel()

    def _tear_down(self):
        """Destroy what configure built (the inverse of ``_configure``)."""
        self._stop_loop()
        for timer in (self._loop_timer, self._diagnostics_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._loop_timer = self._diagnostics_timer = None
        for subscription in [*self._state_subs, self._setpoint_sub, self._latency_sub,
                             self._engaged_sub]:
            if subscription is not None:
                self.destroy_subscription(subscription)
        self._state_subs, self._setpoint_sub, self._latency_sub = [], None, None
        self._engaged_sub, self._engaged = None, None
        self._unwire_mavros()
        for publisher in self._publishers:
            self.destroy_lifecycle_publisher(publisher)
        self._publishers = []
        if self._controller is not None:
            self._failures_before += self._controller.failures
        self._controller = None
        self._state, self._parts, self._fresh_parts = None, {}, set()

    def _warm_up(self):
        """Step the new controller on a hover state, so its first real step is not slow."""
        times_ms = []
        for _ in range(WARM_UP_STEPS):
            started = time.perf_counter()
            self._controller.step(np.zeros(6), np.asarray(WARM_UP_REFERENCE))
            times_ms.append(1e3 * (time.perf_counter() - started))
        self._controller.reset()
        if hasattr(self._controller, 'reset_estimator'):
            self._controller.reset_estimator()
        self.get_logger().info(
            f'configured: controller warmed in {WARM_UP_STEPS} steps '
            f'(first {times_ms[0]:.2f} ms, last {times_ms[-1]:.3f} ms)')

    # ----- set-up -------------------------------------------------------------------------

    def _configure(self):
        """Build the controller and every publisher, subscription and timer."""
        self._controller = self._build(self._settings)
        self._make_publishers()
        # Collect before subscribing (run_node's collection then finds next to nothing): a
        # full pass over start-up's ~10^5 objects takes tens of milliseconds, and states queued
        # meanwhile would reach the callbacks older than state_timeout_s, counted as rejected.
        settle_garbage_collector()
        self._wire(state=True, setpoint=True, loop=True, diagnostics=True)
        self._latency_sub = self.create_subscription(
            Float32, topics.AUTOPILOT_LINK_LATENCY, self._on_link_latency,
            topics.qos(topics.AUTOPILOT_LINK_LATENCY))
        self._engaged_sub = self.create_subscription(
            Bool, topics.AUTOPILOT_ENGAGED, self._on_engaged,
            topics.qos(topics.AUTOPILOT_ENGAGED))

    # ----- set-up -------------------------------------------------------------------------

    def _option(self, name):
        return self._node_settings[name]

    def _build(self, settings, quad=None):
        return make_controller(settings['controller_type'], settings, quad or self._quad)

    def _make_publishers(self):
        create = self._create_publisher
        self._torque_pub = create(
            WrenchStamped, topics.TORQUE_COMMAND, topics.qos(topics.TORQUE_COMMAND))
        self._attitude_pub = create(
            QuaternionStamped, topics.ATTITUDE_TARGET, topics.qos(topics.ATTITUDE_TARGET))
        self._rate_pub = create(
            Vector3Stamped, topics.RATE_TARGET, topics.qos(topics.RATE_TARGET))
        self._diagnostics_pub = create(
            DiagnosticArray, topics.DIAGNOSTICS, topics.qos(topics.DIAGNOSTICS))
        if self._managed:
            self._publishers = [self._torque_pub, self._attitude_pub, self._rate_pub,
                                self._diagnostics_pub]
        self._wire_mavros()

    def _wire_mavros(self):
        """(Re)create the mavros_msgs/AttitudeTarget output and its thrust input."""
        self._unwire_mavros()
        if self._option('mavros_output') == 'none':
            return
        attitude_target = mavros_attitude_target_type()
        # imported here, once, not in the cycle: the drop-in's fields and type_mask
        from msg_bridge.mavros_encode import attitude_target_fields
        self._mavros_fields = attitude_target_fields
        self._mavros_pub = self._create_publisher(
            attitude_target, topics.MAVROS_ATTITUDE_TARGET,
            topics.qos(topics.MAVROS_ATTITUDE_TARGET))
        if self._managed and self._active:
            self._mavros_pub.on_activate(None)  # created while active: enable it at once
        if self._option('mavros_thrust_source') == 'topic':
            self._mavros_thrust_sub = self.create_subscription(
                Float32, topics.THRUST_COMMAND, self._on_mavros_thrust,
                topics.qos(topics.THRUST_COMMAND))

    def _create_publisher(self, msg_type, topic, qos):
        # managed: lifecycle publishers, which drop everything while the node is inactive
        create = self.create_lifecycle_publisher if self._managed else self.create_publisher
        return create(msg_type, topic, qos)

    def _unwire_mavros(self):
        if self._mavros_pub is not None:
            if self._managed:
                self.destroy_lifecycle_publisher(self._mavros_pub)
            else:
                self.destroy_publisher(self._mavros_pub)
        if self._mavros_thrust_sub is not None:
            self.destroy_subscription(self._mavros_thrust_sub)
        self._mavros_pub = self._mavros_thrust_sub = self._mavros_thrust = None

    def _wire(self, state=False, setpoint=False, loop=False, diagnostics=False):
        """(Re)create the subscriptions and timers whose parameters changed."""
        # setpoint first: rclpy serves ready subscriptions in creation order, so a setpoint
        # and a state that arrive together (lockstep) are taken setpoint first, every run
        if setpoint:
            self._subscribe_setpoint()
        if state:
            self._subscribe_state()
        if loop:
            if self._loop_timer is not None:
                self.destroy_timer(self._loop_timer)
            # per_state mode still needs the timer: it is the watchdog there
            self._loop_timer = self.create_timer(self._settings['ts'], self._on_tick)
            if not self._active:  # managed and inactive: activate starts it
                self._loop_timer.cancel()
        if diagnostics:
            if self._diagnostics_timer is not None:
                self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(
                self._option('diagnostics_period_s'), self._publish_diagnostics)
            if not self._active:
                self._diagnostics_timer.cancel()

    def _subscribe_state(self):
        for subscription in self._state_subs:
            self.destroy_subscription(subscription)
        self._parts, self._fresh_parts = {}, set()
        if self._option('state_input') == 'imu':
            wanted = ((Imu, topics.STATE_IMU, self._on_imu),)
        else:
            wanted = ((QuaternionStamped, topics.STATE_ATTITUDE, self._on_attitude),
                      (Vector3Stamped, topics.STATE_RATES, self._on_rates))
        reliable = self._option('reliable_state')
        self._state_subs = [
            self.create_subscription(msg_type, topic, callback,
                                     topics.qos(topic, reliable_state=reliable))
            for msg_type, topic, callback in wanted]

    def _subscribe_setpoint(self):
        if self._setpoint_sub is not None:
            self.destroy_subscription(self._setpoint_sub)
        if self._option('setpoint_input') == 'euler':
            msg_type, topic, callback = (
                Vector3Stamped, topics.SETPOINT_EULER, self._on_setpoint_euler)
        else:
            msg_type, topic, callback = (
                QuaternionStamped, topics.SETPOINT_ATTITUDE, self._on_setpoint_quaternion)
        self._setpoint_sub = self.create_subscription(
            msg_type, topic, callback, topics.qos(topic))

    # ----- inputs -------------------------------------------------------------------------

    def _on_link_latency(self, msg: Float32):
        # the MAVLink bridge's TIMESYNC estimate; a controller of the autopilot's plant
        # predicts over it (set_timing), others ignore it
        latency = float(msg.data)
        if not math.isfinite(latency) or not 0.0 <= latency <= LINK_LATENCY_MAX_S:
            self._reject('link_latency', f'{latency!r} s is not a latency',
                         kind='out_of_range')
            return
        self._link_latency_s = latency

    def _on_engaged(self, msg: Bool):
        engaged = bool(msg.data)
        if engaged != self._engaged:
            self.get_logger().info('the autopilot flies this output: control starts'
                                   if engaged else 'the autopilot does not fly this output:'
                                   ' zero torque, each step afresh')
        self._engaged = engaged

    def _reject(self, source: str, error, numbers=None, kind=None):
        reason = f'{source}_{kind or _rejection_kind(numbers)}'
        self._stats.rejected[reason] += 1
        self.get_logger().warning(f'rejected {source}: {error}', throttle_duration_sec=1.0)

    def _stamp_is_stale(self, stamp: TimeMsg, now: Time) -> bool:
        """Reject (and count) a state message whose stamp is older than the timeout."""
        stamped_ns = stamp_ns(stamp)
        now_ns = now.nanoseconds
        if not watchdog.stamp_is_stale(stamped_ns, now_ns, self._option('state_timeout_s')):
            return False
        age = watchdog.stamp_age_s(stamped_ns, now_ns)
        self._reject('state', f'header stamp {age:.3f} s old (state_timeout_s '
                     f'{self._option("state_timeout_s")} s)', kind='stale_stamp')
        return True

    def _on_imu(self, msg: Imu, info):
        started = time.perf_counter_ns()
        # sensor_msgs/Imu: covariance[0] = -1 means the field holds no estimate
        if msg.orientation_covariance[0] == -1.0 or msg.angular_velocity_covariance[0] == -1.0:
            self._reject('state', 'Imu without orientation or angular velocity',
                         kind='missing_field')
            return
        now = self.get_clock().now()  # the cycle's one reading of the node clock
        if self._stamp_is_stale(msg.header.stamp, now):
            return
        q, rates = quaternion_xyzw(msg.orientation), vector_xyz(msg.angular_velocity)
        try:
            state = frames.ros_imu_to_core_state(q, rates)
        except ValueError as error:
            self._reject('state', error, q + rates)
            return
        latest = Latest(state, msg.header.stamp, now, receipt_ns(info))
        self._stats.record_piece('convert', started)
        self._accept_state(latest, True, now)

    def _on_attitude(self, msg: QuaternionStamped, info):
        now = self.get_clock().now()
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

    def _on_rates(self, msg: Vector3Stamped, info):
        now = self.get_clock().now()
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

    def _accept_part(self, name: str, part: Latest, now: Time):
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
        self._accept_state(state, complete, now)

    def _accept_state(self, state: Latest, complete: bool, now: Time):
        self._state = state
        if self._reference is None:
            self._reference = np.array([0.0, 0.0, state.value[2]])
            self._reference_source = 'hold level at first yaw'
        if complete and self._active and self._option('loop_mode') == 'per_state':
            self._step(now)
            # the loop timer is the watchdog here: restarted by each step, it fires only
            # when no state has come for a period, and then every period (the safe output
            # once the state is stale), so the state -> torque path wakes for nothing else
            self._loop_timer.reset()

    def _on_setpoint_euler(self, msg: Vector3Stamped):
        rpy = vector_xyz(msg.vector)
        if rpy == self._setpoint_converted[0]:  # a setpoint stream repeats itself mostly:
            self._set_reference(self._setpoint_converted[1])  # its conversion costs ~0.1 ms
            return
        try:
            euler = frames.ros_rpy_to_core_euler(rpy)
        except ValueError as error:
            self._reject('setpoint', error, rpy)
            return
        self._setpoint_converted = (rpy, euler)
        self._set_reference(euler)

    def _on_setpoint_quaternion(self, msg: QuaternionStamped):
        q = quaternion_xyzw(msg.quaternion)
        try:
            self._set_reference(frames.ros_quaternion_to_core_euler(q))
        except ValueError as error:
            self._reject('setpoint', error, q)

    def _set_reference(self, euler):
        self._reference = euler
        self._reference_source = 'setpoint'

    # ----- the loop -----------------------------------------------------------------------

    def _state_age(self, now: Optional[Time] = None) -> float:
        """Return the older of the state's receive age and its stamp's age (if stamped)."""
        if self._state is None:
            return float('inf')
        now = self.get_clock().now() if now is None else now
        return watchdog.state_age_s(stamp_ns(self._state.stamp),
                                    self._state.received.nanoseconds, now.nanoseconds)

    def _state_is_stale(self, now: Optional[Time] = None) -> bool:
        return watchdog.state_is_stale(self._state_age(now), self._option('state_timeout_s'))

    def _on_tick(self):
        if self._option('loop_mode') == 'timer':
            self._step()
        elif self._state_is_stale():
            self._hold_safe_output()

    def _step(self, now: Optional[Time] = None):
        """One control step on the latest state; ``now``: the node clock, if just read."""
        if self._state_is_stale(now):
            self._hold_safe_output()
            return
        if self._safe_since is not None:
            self._resume_control()
        state = self._state
        stats = self._stats
        engaged = self._engaged is not False
        if not engaged:  # nothing sent acts: build on none of it
            self._controller.reset()
            self._commands.clear()
            stats.steps_not_engaged += 1
        try:
            started = time.perf_counter_ns()
            predicted = self._compensated(state)
            started = stats.record_piece('compensation', started)
            torque, info = self._controller.step(predicted, self._reference)
            stats.record_piece('step', started)
        except ValueError as error:
            self._stats.controller_errors += 1
            self.get_logger().error(f'controller step failed: {error}',
                                    throttle_duration_sec=1.0)
            self._publish_safe('controller error', state.stamp)
            return
        self._stats.record_step(info)
        if not engaged:
            # Send zero torque and keep no memory of the step: whenever the autopilot takes
            # over, the torque it holds (zero) is the one the controller's memory (at rest)
            # and delay compensation assume, however late the engagement is heard here.
            # The targets still go out (a fresh step's): PX4's own loops fly those.
            self._controller.reset()
            torque = ZERO_TORQUE
        self._publish_outputs(torque, info, state)

    def _compensated(self, state: Latest) -> np.ndarray:
        """Return the state predicted to when this step's torque acts (lockstep: as is)."""
        if not self._option('delay_compensation'):
            return state.value
        measured = Time.from_msg(state.stamp, clock_type=self.get_clock().clock_type)
        if measured.nanoseconds == 0:  # unstamped: the receive time is the best we know
            measured = state.received
        now = self.get_clock().now()  # read again: the prediction runs to when it acts
        if hasattr(self._controller, 'set_timing'):
            return self._time_autopilot_step(state, measured, now)
        delay = self._option('actuation_delay_s')
        horizon = (now - measured).nanoseconds * 1e-9 + delay
        horizon = min(horizon, self._option('state_timeout_s') + delay)
        self._stats.last_compensation_s = horizon
        # the torques sent since the state was measured, each from when it acts
        schedule = torques_in_effect(self._commands, measured.nanoseconds,
                                     int(round(delay * NS_PER_S)))
        try:  # plain float math: an overflow raises, a nan or inf can still come out
            predicted = predict_state_through(self._quad, state.value, schedule, horizon)
        except (ValueError, OverflowError):  # math.sin(inf) and the like
            predicted = None
        if predicted is None or not all(map(math.isfinite, predicted.tolist())):
            # a finite state far outside the model's range (say 1e300 rad/s) has no
            # prediction; the controller itself answers such a state with its fallback
            self._stats.compensation_skipped += 1
            self.get_logger().warning(
                'delay compensation skipped: the state cannot be predicted '
                f'(rates {state.value[3:].tolist()} rad/s)', throttle_duration_sec=1.0)
            return state.value
        return predicted

    def _time_autopilot_step(self, state: Latest, measured: Time, now: Time) -> np.ndarray:
        """
        Tell a controller of the autopilot's plant how old the state is and the link's delay.

        It predicts through the autopilot's rate loop itself (flmpc_rate). The bridge
        stamps the autopilot's attitude when it arrives, so the state is older than its
        stamp by the downlink's latency; the command then takes the uplink's latency to
        act. Both are the bridge's measured one-way latency, or the controller's
        ``link_delay_s`` until the bridge reports one.
        """
        latency = self._link_latency_s
        age = (now - measured).nanoseconds * 1e-9 + (latency or 0.0)
        age = min(age, self._option('state_timeout_s') + (latency or 0.0))
        self._controller.set_timing(age, latency, now_s=now.nanoseconds * 1e-9)
        self._stats.last_compensation_s = age + (
            latency if latency is not None else self._settings['link_delay_s'])
        return state.value

    def _publish_outputs(self, torque, info, state: Latest):
        """Publish the torque at once (latency ends there), then the targets."""
        stamp = state.stamp
        torque_flu = frames.body_frd_to_flu(torque)
        if not all(map(math.isfinite, torque_flu.tolist())):
            self._stats.non_finite_outputs += 1
            self._publish_safe('non-finite output', stamp)
            return
        started = time.perf_counter_ns()
        self._publish_torque(torque_flu, stamp)
        started = self._stats.record_piece('publish_torque', started)
        if state.answered:  # its latency was taken at the first answer; this is its age
            self._stats.states_reused += 1
        else:
            state.answered = True
            self._stats.record_latency((time.time_ns() - state.receipt_ns) * 1e-9)
        self._targets_due -= 1
        if self._targets_due > 0:
            return
        self._targets_due = self._option('target_divisor')
        mavros = self._mavros_pub is not None and self._mavros_pub.get_subscription_count()
        attitude_wanted = self._attitude_pub.get_subscription_count()
        rate_wanted = self._rate_pub.get_subscription_count()
        if not (attitude_wanted or rate_wanted or mavros):
            return
        attitude = frames.core_euler_to_ros_quaternion(info.predicted_attitude)
        rates_flu = frames.body_frd_to_flu(info.predicted_rates)
        if not (np.all(np.isfinite(attitude)) and np.all(np.isfinite(rates_flu))):
            self._stats.non_finite_outputs += 1  # the torque was finite and went out
            return
        if attitude_wanted:
            target = self._attitude_msg
            target.header.stamp = stamp
            q = target.quaternion
            q.x, q.y, q.z, q.w = (float(v) for v in attitude)
            self._publish(self._attitude_pub, target)
            self._stats.targets_published['attitude'] += 1
        if rate_wanted:
            rate = self._rate_msg
            rate.header.stamp = stamp
            rate.vector.x, rate.vector.y, rate.vector.z = (float(v) for v in rates_flu)
            self._publish(self._rate_pub, rate)
            self._stats.targets_published['rate'] += 1
        if mavros:
            self._publish_mavros(attitude, rates_flu, stamp)
        self._stats.record_piece('publish_targets', started)

    def _on_mavros_thrust(self, msg: Float32):
        self._mavros_thrust = Latest(float(msg.data), None, self.get_clock().now(), 0)

    def _publish_mavros(self, attitude_xyzw, rates_flu, stamp: TimeMsg):
        """Publish the targets as mavros_msgs/AttitudeTarget (msg_bridge.mavros_encode)."""
        if self._option('mavros_thrust_source') == 'parameter':
            thrust = self._option('mavros_hover_thrust')
        else:
            held = self._mavros_thrust
            age = math.inf if held is None else \
                (self.get_clock().now() - held.received).nanoseconds / NS_PER_S
            if age > self._option('state_timeout_s'):
                self._mavros_counts['not_sent_thrust_stale'] += 1
                return  # nothing, rather than a stale thrust: MAVROS's offboard failsafe acts
            thrust = held.value
        try:
            fields = self._mavros_fields(
                self._option('mavros_output'), attitude_xyzw, rates_flu, thrust)
        except ValueError as error:
            self._mavros_counts['not_sent_invalid'] += 1
            self.get_logger().warning(f'AttitudeTarget not sent: {error}',
                                      throttle_duration_sec=1.0)
            return
        msg = self._mavros_pub.msg_type()
        msg.header.stamp, msg.header.frame_id = stamp, topics.WORLD_FRAME_ID
        msg.type_mask = fields.type_mask
        o = msg.orientation
        o.x, o.y, o.z, o.w = fields.orientation_xyzw
        msg.body_rate.x, msg.body_rate.y, msg.body_rate.z = fields.body_rate_flu
        msg.thrust = float(fields.thrust)
        self._publish(self._mavros_pub, msg)
        self._mavros_counts['published'] += 1

    def _publish_torque(self, torque_flu, stamp: TimeMsg):
        now_ns = self.get_clock().now().nanoseconds
        if self._commands and now_ns < self._commands[-1][0]:
            self._commands.clear()  # the clock jumped back (a sim reset): the times are void
        self._commands.append(  # what acts over the next delay (safe zeros too)
            (now_ns, frames.body_flu_to_frd(torque_flu)))
        msg = self._torque_msg
        msg.header.stamp = stamp
        msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (
            float(v) for v in torque_flu)
        self._publish(self._torque_pub, msg)

    def _publish(self, publisher, msg):
        """
        Publish, and count and log a publish that blocked the loop for more than Ts.

        Fast DDS 2.14 can hold a lock the publish needs while its discovery thread waits
        up to 1 s on the shared-memory port of a peer that died (docs/reliability.md).
        Every publish of this node runs on the loop's one thread, so each is timed.
        """
        started = time.perf_counter()
        publisher.publish(msg)
        took = time.perf_counter() - started
        if took > self._settings['ts']:
            stats = self._stats
            stats.publish_stalls += 1
            stats.publish_stall_max_s = max(stats.publish_stall_max_s, took)
            self.get_logger().warning(
                f'{publisher.topic_name} publish blocked the loop for {took:.3f} s '
                '(in the middleware)')

    def _hold_safe_output(self):
        """Publish the safe output for a stale state; log once when the watchdog trips."""
        now = self.get_clock().now()
        if self._safe_since is None:
            self._safe_since = now
            waiting = self._state is None  # start-up: normal, not a fault
            detail = 'no state received yet' if waiting else \
                f'state age {self._state_age():.3f} s'
            # one line per trip, stamped by the logger: the record of when control stopped
            timeout = self._option('state_timeout_s')
            message = f'watchdog tripped ({detail} > state_timeout_s {timeout} s): ' \
                'publishing zero torque'
            # two call sites: rclpy refuses a new severity at a site that has logged
            if waiting:
                self.get_logger().info(message)
            else:
                self.get_logger().warning(message)
        self._publish_safe('state stale', now.to_msg())

    def _resume_control(self):
        """Start the controller afresh: its memory predates the gap."""
        # An incremental MPC would take the state change over the whole gap for one
        # period's, and build on an input that was not applied: zero torque was.
        self._controller.reset()
        held = (self.get_clock().now() - self._safe_since).nanoseconds / NS_PER_S
        self._safe_since = None
        self.get_logger().info(f'state fresh again: control resumed after {held:.3f} s safe')

    def _publish_safe(self, reason: str, stamp: TimeMsg):
        self._stats.record_safe(reason)
        self._publish_torque(ZERO_TORQUE, stamp)

    # ----- parameters ---------------------------------------------------------------------

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Validate the whole new set and build its controller; refuse with the reason."""
        self._pending = None
        controller_changes = schema_changes(parameters, CONTROLLER_SCHEMA)
        model_changes = schema_changes(parameters, QUADROTOR_SCHEMA)
        node_changes = schema_changes(parameters, NODE_SCHEMA)
        if not controller_changes and not model_changes and not node_changes:
            return SetParametersResult(successful=True)
        if node_changes.get('managed', self._managed) != self._managed:
            return SetParametersResult(
                successful=False, reason='managed is read at start-up: restart the node')
        if node_changes.get('mavros_output', 'none') != 'none':
            try:
                mavros_attitude_target_type()
            except ValueError as error:
                return SetParametersResult(successful=False, reason=str(error))
        try:
            settings = self._settings.updated(controller_changes)
            model_settings = self._model_settings.updated(model_changes)
            node_settings = self._node_settings.updated(node_changes)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        controller = None
        if controller_changes or model_changes:
            try:
                controller = self._build(settings, quadrotor_params(model_settings))
            except Exception as error:  # noqa: BLE001 - any build failure refuses the change
                return SetParametersResult(
                    successful=False, reason=f'cannot build the controller: {error}')
        self._pending = (settings, model_settings, node_settings, controller)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters):
        # Commit only here: rclpy may still refuse the set in a later on-set callback.
        if self._pending is None:
            return
        (settings, model_settings, node_settings, controller), self._pending = \
            self._pending, None
        old, old_node = self._settings, self._node_settings
        self._settings, self._node_settings = settings, node_settings
        self._model_settings, self._quad = model_settings, quadrotor_params(model_settings)
        configured = self._controller is not None  # managed and unconfigured: not yet
        if controller is not None and configured:
            self._failures_before += self._controller.failures
            self._controller = controller
        if old_node['statistics_window'] != node_settings['statistics_window']:
            self._stats.restart_windows(node_settings['statistics_window'])
        if configured and any(p.name == 'estimator_reset' and p.value for p in parameters):
            # every set to true resets, also when it already was true
            self._controller.reset_estimator()
            self.get_logger().info('online model estimate reset to the nominal model')

        def changed(*names):
            return any(old_node[n] != node_settings[n] for n in names)

        if configured and changed('mavros_output', 'mavros_thrust_source'):
            self._wire_mavros()
        if configured:  # else configure wires them all from the new values
            self._wire(state=changed('state_input', 'reliable_state'),
                       setpoint=changed('setpoint_input'),
                       loop=old['ts'] != settings['ts'],
                       diagnostics=changed('diagnostics_period_s'))
        self.get_logger().info('parameters updated: ' + ', '.join(p.name for p in parameters))

    # ----- diagnostics --------------------------------------------------------------------

    def _level_and_message(self):
        problems = self._stats.problems()
        grew = [now > before for now, before in zip(problems, self._problems_reported)]
        self._problems_reported = problems
        if self._state_is_stale():
            detail = 'no state received' if self._state is None else \
                f'age {self._state_age():.3f} s'
            return DiagnosticStatus.ERROR, f'state stale ({detail})'
        if any(grew):
            names = ('solver fallback', 'controller error', 'non-finite output',
                     'rejected input')
            return DiagnosticStatus.WARN, ', '.join(n for n, g in zip(names, grew) if g)
        return DiagnosticStatus.OK, 'running'

    def _diagnostic_values(self) -> dict:
        stats = self._stats
        solve = stats.step_summary()
        values = {
            'controller_type': self._settings['controller_type'],
            'steps': stats.steps,
            **{f'step_ms_{key}': f'{value:.4f}' for key, value in solve.items()},
            **{f'latency_ms_{key}': f'{value:.4f}'
               for key, value in stats.latency_summary().items()},
            'statistics_samples': len(stats.latency_ms),
            'states_reused': stats.states_reused,
            'targets_published.attitude': stats.targets_published['attitude'],
            'targets_published.rate': stats.targets_published['rate'],
            'last_status': stats.last_status,
            'solver_failures': self._failures_before + self._controller.failures,
            'rejected_inputs': sum(stats.rejected.values()),
            **{f'rejected_inputs.{reason}': count for reason, count in stats.rejected.items()},
            **stats.cycle_summary(),
            'diagnostics_period_s': self._option('diagnostics_period_s'),
            'state_age_s': f'{self._state_age():.4f}',
            'delay_compensation_s': f'{self._stats.last_compensation_s:.4f}',
            'delay_compensation_skipped': self._stats.compensation_skipped,
            'safe_output_count': stats.safe_outputs,
            'controller_errors': stats.controller_errors,
            'non_finite_outputs': stats.non_finite_outputs,
            'publish_stalls': stats.publish_stalls,
            'autopilot_engaged': 'unknown' if self._engaged is None else self._engaged,
            'steps_not_engaged': stats.steps_not_engaged,
            'publish_stall_max_s': f'{stats.publish_stall_max_s:.4f}',
            'reference_source': self._reference_source,
            'link_latency_s': 'none' if self._link_latency_s is None
            else f'{self._link_latency_s:.4f}',
        }
        if self._option('mavros_output') != 'none':
            values.update({f'mavros.{key}': count for key, count in
                           {'published': 0, 'not_sent_thrust_stale': 0, 'not_sent_invalid': 0,
                            **self._mavros_counts}.items()})
        # what a controller reports of itself: the autopilot plant's timing (flmpc_rate),
        # an online model estimate
        for prefix, report in (('timing', 'timing_report'), ('estimator', 'estimator_report')):
            if hasattr(self._controller, report):
                values.update({f'{prefix}.{key}': _diagnostic_text(value)
                               for key, value in getattr(self._controller, report)().items()})
        return {key: str(value) for key, value in values.items()}

    def _publish_diagnostics(self):
        started = time.perf_counter_ns()
        status = DiagnosticStatus()
        status.name = f'{self.get_fully_qualified_name()}: attitude controller'
        status.hardware_id = 'flmpc_ros'
        status.level, status.message = self._level_and_message()
        status.values = [KeyValue(key=k, value=v) for k, v in self._diagnostic_values().items()]
        report = DiagnosticArray()
        report.header.stamp = self.get_clock().now().to_msg()
        report.status = [status]
        self._publish(self._diagnostics_pub, report)
        self._stats.diagnostics_ns.append(time.perf_counter_ns() - started)


# ----- command line -----------------------------------------------------------------------


def strip_ros_args(args):
    """Drop the ``--ros-args ... [--]`` sections, which belong to rclpy."""
    kept, in_ros = [], False
    for arg in args:
        if arg == '--ros-args':
            in_ros = True
        elif in_ros and arg == '--':
            in_ros = False
        elif not in_ros:
            kept.append(arg)
    return kept


def _parameter_help() -> str:
    defaults = {**load_controller_settings().raw(), **load_quadrotor_settings().raw(),
                **NODE_DEFAULTS}
    lines = ['parameters (set with --ros-args -p name:=value or --params-file FILE):']
    for spec in NODE_SCHEMA + CONTROLLER_SCHEMA + QUADROTOR_SCHEMA:
        value = defaults[spec.name]
        shown = list(value) if isinstance(value, tuple) else value
        lines.append(f'  {spec.name} = {shown!r}  (valid: {constraint_text(spec)})')
        lines.append(f'      {spec.description}')
    return '\n'.join(lines)


def parse_command_line(argv):
    """Handle ``--help`` (and reject unknown options) before ROS starts."""
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            'flmpc_ros attitude controller node. Subscribes to '
            f'{topics.STATE_IMU} (or {topics.STATE_ATTITUDE} + {topics.STATE_RATES}) and '
            f'{topics.SETPOINT_EULER} (or {topics.SETPOINT_ATTITUDE}); publishes '
            f'{topics.TORQUE_COMMAND}, {topics.ATTITUDE_TARGET}, {topics.RATE_TARGET} '
            f'and {topics.DIAGNOSTICS}.\n\nusage with ROS arguments:\n'
            f'  {NODE_NAME} --ros-args --params-file config/flmpc.yaml -p loop_mode:=per_state'),
        epilog=_parameter_help())
    return parser.parse_args(strip_ros_args(argv[1:]))


def main(args=None):
    """Run the node; ``args`` is a full argv (program name first), default ``sys.argv``."""
    argv = list(sys.argv if args is None else args)
    parse_command_line(argv)
    return run_node(ControllerNode, NODE_NAME, argv)
