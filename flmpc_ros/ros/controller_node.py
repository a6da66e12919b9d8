"""
The attitude controller node: state and setpoint in, body torque out.

An adapter around ``flmpc_ros.core.controllers``: every frame conversion is
``flmpc_ros.ros.frames``, every topic name and QoS is ``flmpc_ros.ros.topics``, every
controller parameter is ``flmpc_ros.core.config.CONTROLLER_SCHEMA``. No control math
lives here. The node keeps the lifecycle, the parameters and the loop; its parts are
``controller_inputs`` (state and setpoint), ``delay_compensation``,
``controller_diagnostics`` (statistics and ``/diagnostics``) and ``mavros_output`` (the
MAVROS drop-in, a null object while ``mavros_output`` is none).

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

from collections import Counter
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
from flmpc_ros.ros import controller_status, frames, lifecycle, topics, watchdog
from flmpc_ros.ros.choices import LOOP_MODES
from flmpc_ros.ros.controller_diagnostics import ControllerDiagnostics
from flmpc_ros.ros.controller_inputs import AutopilotInputs, Latest, SetpointInput, StateInput
from flmpc_ros.ros.controller_status import ControllerStatus
from flmpc_ros.ros.delay_compensation import DelayCompensation
from flmpc_ros.ros.mavros_output import mavros_attitude_target_type, MavrosOutput
from flmpc_ros.ros.mavros_output import NoMavrosOutput
from flmpc_ros.ros.messages import NS_PER_S, set_xyz
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main, settle_garbage_collector
from flmpc_ros.ros.params import declare_schema, RuntimeParameters, SettingsGroup
from flmpc_ros.ros.realtime import set_loop_thread_priority
from flmpc_ros.ros.target_outputs import TargetOutputs
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.node import Node
from rclpy.time import Time

NODE_NAME = 'controller'
ZERO_TORQUE = np.zeros(3)  # FRD, N*m: the safe output, and the output while not engaged
ZERO_TORQUE.setflags(write=False)
WARM_UP_STEPS = 20  # configure's steps on a hover state: solver set-up and compiled kernels
WARM_UP_REFERENCE = (0.1, -0.1, 0.2)  # rad: a step the bounds act on, so every path runs
MAVROS_OUTPUTS = ('none', 'attitude', 'rates', 'attitude_rates')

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
              choices=LOOP_MODES),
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
              'fields; none: not', choices=MAVROS_OUTPUTS),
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
    ParamSpec('fifo_priority', 'int', '-',
              "SCHED_FIFO priority of the control loop's own thread (the middleware's threads "
              'stay on the normal scheduler); refused, with the reason logged, while the host '
              'has no core to spare beside the FIFO loops already running; 0: the normal '
              'scheduler', 0, 99),
    ParamSpec('managed', 'bool', '-',
              'a lifecycle node: start unconfigured, publish only while active (read at '
              'start-up only)'),
)
# every parameter but managed changes at run time (the controller is rebuilt for a change)
PARAMETER_SCHEMA = CONTROLLER_SCHEMA + QUADROTOR_SCHEMA + NODE_SCHEMA
LIVE_PARAMETERS = tuple(spec.name for spec in PARAMETER_SCHEMA if spec.name != 'managed')
CONTROL_PARAMETERS = frozenset(spec.name for spec in CONTROLLER_SCHEMA + QUADROTOR_SCHEMA)
NODE_DEFAULTS = load_node_defaults('controller_node.yaml', '/**/controller', NODE_SCHEMA)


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
        self.managed = self._option('managed')
        self._active = not self.managed  # unmanaged: active from the start, as always
        self._controller = None  # built on configure (unmanaged: now)
        self._diagnostics = ControllerDiagnostics(self, self._option('statistics_window'))
        self._stats = self._diagnostics.stats
        self._inputs = StateInput(
            self, lambda: self._option('state_timeout_s'), self._diagnostics.reject,
            self._accept_state, lambda started: self._stats.record_piece('convert', started))
        self._setpoint = SetpointInput(self, self._diagnostics.reject)
        self._compensation = DelayCompensation(self)
        self._controlling = False  # the last torque out was computed, not the safe one
        self._status_timer = None
        self._safe_since: Optional[Time] = None  # when the watchdog last tripped, if it holds
        self._autopilot = AutopilotInputs(self, self._diagnostics.reject)
        self._loop_timer = self._diagnostics_timer = None
        self._mavros = NoMavrosOutput()
        self._targets: Optional[TargetOutputs] = None  # built on configure
        self._mavros_counts = Counter()  # kept across rewiring, like every other count
        self._targets_due = 1  # steps until the targets go out again (target_divisor)
        # built once and refilled each cycle: a publish serializes the message at once
        self._torque_msg = WrenchStamped()
        self._torque_msg.header.frame_id = topics.BODY_FRAME_ID
        self._runtime_parameters = RuntimeParameters(
            self, PARAMETER_SCHEMA,
            SettingsGroup(self._settings, self._model_settings, self._node_settings),
            LIVE_PARAMETERS, apply=self._apply_parameters, prepare=self._prepare_parameters,
            triggers=('estimator_reset',))
        summary = (f"{self._settings['controller_type']} at ts={self._settings['ts']} s, "
                   f"state_input={self._option('state_input')}, "
                   f"loop_mode={self._option('loop_mode')}")
        self.start(self.managed, summary)
        # the node is built and spun on one thread (the loop's); parameter callbacks too
        set_loop_thread_priority(self._option('fifo_priority'), self.get_logger())

    @property
    def _state(self) -> Optional[Latest]:
        return self._inputs.state

    # ----- lifecycle (managed: true; configure, cleanup, error: lifecycle.ManagedNode) --

    def _after_configure(self):
        self._warm_up()

    def on_activate(self, state):
        """Start the loop afresh: the controller's memory is the warm-up's or older."""
        result = super().on_activate(state)  # the publishers first
        if result != lifecycle.SUCCESS:
            return result
        self._controller.reset()
        self._compensation.clear()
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
        if self._status_timer is not None:
            self.destroy_timer(self._status_timer)
        self._status_timer = None
        self._controlling = False
        self._inputs.forget()
        self._setpoint.destroy()
        self._autopilot.destroy()
        self._mavros.destroy()
        self._mavros = NoMavrosOutput()
        self._destroy_kept()  # the publishers (make_publisher keeps them when managed)
        self._targets = None
        self._diagnostics.retire(self._controller)
        self._controller = None

    def _warm_up(self):
        """Step the new controller on a hover state, so its first real step is not slow."""
        times_ms = []
        for _ in range(WARM_UP_STEPS):
            started = time.perf_counter()
            self._controller.step(np.zeros(6), np.asarray(WARM_UP_REFERENCE))
            times_ms.append(1e3 * (time.perf_counter() - started))
        self._controller.reset()
        self._controller.reset_estimator()
        self.get_logger().info(
            f'configured: controller warmed in {WARM_UP_STEPS} steps '
            f'(first {times_ms[0]:.2f} ms, last {times_ms[-1]:.3f} ms)')

    # ----- set-up -------------------------------------------------------------------------

    def _configure(self):
        """Build the controller and every publisher, subscription and timer."""
        self._controller = self._build(self._settings)
        self._make_publishers()
        # Collect before subscribing (run_node's collection then finds next to nothing):
        # a full pass over start-up's objects is long enough that states queued meanwhile
        # would reach the callbacks older than state_timeout_s, counted as rejected.
        settle_garbage_collector()
        self._wire(state=True, setpoint=True, loop=True, diagnostics=True)
        self._autopilot.subscribe()
        # every period, so that a controller that dies or hangs goes quiet to the bridges
        self._status_timer = self.create_timer(topics.CONTROLLER_STATUS_PERIOD_S,
                                               self._publish_status)

    def _option(self, name):
        return self._node_settings[name]

    def _build(self, settings, quad=None):
        return make_controller(settings['controller_type'], settings, quad or self._quad)

    def _make_publishers(self):
        create = self.make_publisher
        self._torque_pub = create(
            WrenchStamped, topics.TORQUE_COMMAND, topics.qos(topics.TORQUE_COMMAND))
        self._targets = TargetOutputs(self, self._stats.targets_published)
        self._diagnostics_pub = create(
            DiagnosticArray, topics.DIAGNOSTICS, topics.qos(topics.DIAGNOSTICS))
        self._status_pub = create(
            DiagnosticStatus, topics.CONTROLLER_STATUS, topics.qos(topics.CONTROLLER_STATUS))
        self._wire_mavros()

    def _wire_mavros(self):
        """(Re)create the MAVROS drop-in: a MavrosOutput, or nothing (mavros_output none)."""
        self._mavros.destroy()
        self._mavros = NoMavrosOutput()
        if self._option('mavros_output') == 'none':
            return
        self._mavros = MavrosOutput(self, self._mavros_counts)
        if self.managed and self._active:
            self._mavros.publisher.on_activate(None)  # created while active: enable it now

    def _wire(self, state=False, setpoint=False, loop=False, diagnostics=False):
        """(Re)create the subscriptions and timers whose parameters changed."""
        # setpoint first: rclpy serves ready subscriptions in creation order, so a setpoint
        # and a state that arrive together (lockstep) are taken setpoint first, every run
        if setpoint:
            self._setpoint.subscribe(self._option('setpoint_input'))
        if state:
            self._inputs.subscribe(self._option('state_input'), self._option('reliable_state'))
        if loop:
            # per_state mode still needs the timer: it is the watchdog there
            self._loop_timer = self._restart_timer(
                self._loop_timer, self._settings['ts'], self._on_tick)
        if diagnostics:
            self._diagnostics_timer = self._restart_timer(
                self._diagnostics_timer, self._option('diagnostics_period_s'),
                self._publish_diagnostics)

    def _restart_timer(self, timer, period_s: float, callback):
        if timer is not None:
            self.destroy_timer(timer)
        timer = self.create_timer(period_s, callback)
        if not self._active:  # managed and inactive: activate starts it
            timer.cancel()
        return timer

    # ----- inputs -------------------------------------------------------------------------

    def _accept_state(self, state: Latest, complete: bool, now: Time):
        self._setpoint.hold_level(state.value)
        if complete and self._active and self._option('loop_mode') == 'per_state':
            self._step(now)
            # the loop timer is the watchdog here: restarted by each step, it fires only
            # when no state has come for a period, and then every period (the safe output
            # once the state is stale), so the state -> torque path wakes for nothing else
            self._loop_timer.reset()

    # ----- the loop -----------------------------------------------------------------------

    def _state_age(self, now: Optional[Time] = None) -> float:
        return self._inputs.age(self.get_clock().now() if now is None else now)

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
        engaged = self._autopilot.engaged is not False
        if not engaged:  # nothing sent acts: build on none of it
            self._controller.reset()
            self._compensation.clear()
            stats.steps_not_engaged += 1
        note_state_age = getattr(self._controller, 'note_state_age', None)
        if note_state_age is not None:  # the recovery supervisor hands back on a fresh stream
            note_state_age(self._state_age(now))
        try:
            started = time.perf_counter_ns()
            predicted = self._compensation.state_for_step(state)
            started = stats.record_piece('compensation', started)
            torque, info = self._controller.step(predicted, self._setpoint.reference)
            stats.record_piece('step', started)
        except ValueError as error:
            stats.controller_errors += 1
            self.get_logger().error(f'controller step failed: {error}',
                                    throttle_duration_sec=1.0)
            self._publish_safe('controller error', state.stamp)
            return
        self._diagnostics.record_step(info)
        if not engaged:
            # Send zero torque and keep no memory of the step: whenever the autopilot takes
            # over, the torque it holds (zero) is the one the controller's memory (at rest)
            # and delay compensation assume, however late the engagement is heard here.
            # The targets still go out (a fresh step's): PX4's own loops fly those.
            self._controller.reset()
            torque = ZERO_TORQUE
        self._publish_outputs(torque, info, state)

    def _publish_outputs(self, torque, info, state: Latest):
        """Publish the torque at once (latency ends there), then the targets."""
        stamp, stats = state.stamp, self._stats
        torque_flu = frames.body_frd_to_flu(torque)
        if not all(map(math.isfinite, torque_flu.tolist())):
            stats.non_finite_outputs += 1
            self._publish_safe('non-finite output', stamp)
            return
        started = time.perf_counter_ns()
        self._publish_torque(torque_flu, stamp)
        self._say_controlling(True)
        started = stats.record_piece('publish_torque', started)
        if state.answered:  # its latency was taken at the first answer; this is its age
            stats.states_reused += 1
        else:
            state.answered = True
            stats.record_latency((time.time_ns() - state.receipt_ns) * 1e-9)
        self._targets_due -= 1
        if self._targets_due > 0:
            return
        self._targets_due = self._option('target_divisor')
        if not self._targets.wanted(self._mavros):
            return
        if not self._targets.publish(info, stamp, self._mavros):
            stats.non_finite_outputs += 1  # the torque was finite and went out
            return
        stats.record_piece('publish_targets', started)

    def _publish_torque(self, torque_flu, stamp: TimeMsg):
        # what acts over the next delay (safe zeros too)
        self._compensation.record(self.get_clock().now().nanoseconds,
                                  frames.body_flu_to_frd(torque_flu))
        msg = self._torque_msg
        msg.header.stamp = stamp
        set_xyz(msg.wrench.torque, torque_flu)
        self.publish_timed(self._torque_pub, msg)

    def publish_timed(self, publisher, msg):
        """
        Publish, and count and log a publish that blocked the loop for more than Ts.

        Fast DDS can hold a lock the publish needs while its discovery thread waits on
        the shared-memory port of a peer that died (docs/reliability.md). Every publish
        of this node runs on the loop's one thread, so each is timed.
        """
        started = time.perf_counter()
        publisher.publish(msg)
        took = time.perf_counter() - started
        if took > self._settings['ts']:
            self._stats.record_publish(took)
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
        self._say_controlling(False)

    def _say_controlling(self, controlling: bool):
        """Tell the bridges at once when the torque changes kind (computed or safe)."""
        if controlling != self._controlling:
            self._controlling = controlling
            self._publish_status()

    def _publish_status(self):
        """Publish controller/status: whether the outputs are computed on a fresh state."""
        age = self._state_age()
        stale = watchdog.state_is_stale(age, self._option('state_timeout_s'))
        status = ControllerStatus(
            controlling=bool(self._active and self._controlling and not stale), stale=stale,
            state_age_s=age if age >= 0.0 else math.inf,   # negative: the clock jumped back
            engaged=self._autopilot.engaged, recovery=self._stats.mode == 'recovery')
        self._status_pub.publish(controller_status.to_message(status, DiagnosticStatus,
                                                              KeyValue))

    # ----- parameters ---------------------------------------------------------------------

    def _prepare_parameters(self, values: SettingsGroup, changed: set):
        """Check what a change needs beyond its schema and build its controller."""
        if 'mavros_output' in changed and values['mavros_output'] != 'none':
            mavros_attitude_target_type()  # ValueError: no mavros_msgs here
        if not changed & CONTROL_PARAMETERS:
            return None
        settings, model_settings, _ = values.parts
        try:
            return self._build(settings, quadrotor_params(model_settings))
        except Exception as error:  # noqa: BLE001 - any build failure refuses the change
            raise ValueError(f'cannot build the controller: {error}') from error

    def _apply_parameters(self, old_values, values, changed, controller):
        """Take a change ``RuntimeParameters`` accepted: commit it and rewire what it moved."""
        old, _, old_node = old_values.parts
        settings, model_settings, node_settings = values.parts
        self._settings, self._node_settings = settings, node_settings
        self._model_settings, self._quad = model_settings, quadrotor_params(model_settings)
        configured = self._controller is not None  # managed and unconfigured: not yet
        if controller is not None and configured:
            self._diagnostics.retire(self._controller)
            self._controller = controller
        if old_node['statistics_window'] != node_settings['statistics_window']:
            self._stats.restart_windows(node_settings['statistics_window'])
        if configured and 'estimator_reset' in changed and node_settings['estimator_reset']:
            # every set to true resets, also when it already was true
            self._controller.reset_estimator()
            self.get_logger().info('online model estimate reset to the nominal model')

        def changed(*names):
            return any(old_node[n] != node_settings[n] for n in names)

        if changed('fifo_priority'):
            set_loop_thread_priority(node_settings['fifo_priority'], self.get_logger())
        if configured and changed('mavros_output', 'mavros_thrust_source'):
            self._wire_mavros()
        if configured:  # else configure wires them all from the new values
            self._wire(state=changed('state_input', 'reliable_state'),
                       setpoint=changed('setpoint_input'),
                       loop=old['ts'] != settings['ts'],
                       diagnostics=changed('diagnostics_period_s'))

    # ----- diagnostics --------------------------------------------------------------------

    def _publish_diagnostics(self):
        stale = self._state_is_stale()
        detail = 'no state received' if self._state is None else \
            f'age {self._state_age():.3f} s'
        link, engaged = self._autopilot.link_latency_s, self._autopilot.engaged
        loop = {
            'controller_type': self._settings['controller_type'],
            'diagnostics_period_s': self._option('diagnostics_period_s'),
            'state_age_s': f'{self._state_age():.4f}',
            'autopilot_engaged': 'unknown' if engaged is None else engaged,
            'reference_source': self._setpoint.source,
            'link_latency_s': 'none' if link is None else f'{link:.4f}',
            **self._mavros.diagnostic_values(),
        }
        self._diagnostics.publish(lambda report: self.publish_timed(self._diagnostics_pub,
                                                                    report),
                                  self._controller, stale, detail, loop)


def main(args=None):
    """Run the node; ``args`` is a full argv (program name first), default ``sys.argv``."""
    return run_node_main(ControllerNode, NODE_NAME, args, NODE_HELP)


def _help_parameters():
    """Return the controller's schema rows with their shipped defaults, for ``--help``."""
    defaults = {**load_controller_settings().raw(), **load_quadrotor_settings().raw(),
                **NODE_DEFAULTS}
    return [(spec, defaults[spec.name])
            for spec in NODE_SCHEMA + CONTROLLER_SCHEMA + QUADROTOR_SCHEMA]


NODE_HELP = NodeHelp(
    description=(
        'flmpc_ros attitude controller node. Subscribes to '
        f'{topics.STATE_IMU} (or {topics.STATE_ATTITUDE} + {topics.STATE_RATES}) and '
        f'{topics.SETPOINT_EULER} (or {topics.SETPOINT_ATTITUDE}); publishes '
        f'{topics.TORQUE_COMMAND}, {topics.ATTITUDE_TARGET}, {topics.RATE_TARGET} '
        f'and {topics.DIAGNOSTICS}.'),
    example='--ros-args --params-file config/flmpc.yaml -p loop_mode:=per_state',
    parameters=_help_parameters)


if __name__ == '__main__':
    sys.exit(main())
