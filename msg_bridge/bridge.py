"""
The ``mavlink_bridge`` node: controller setpoints to the autopilot, its attitude back.

A thin adapter: the MAVLink link (connection, heartbeats, target ids, stream
requests, signing) is ``msg_bridge.link``, every message field and frame change is
``msg_bridge.encode`` (through ``flmpc_ros.ros.frames``), every topic name and QoS is
``flmpc_ros.ros.topics``, every parameter is ``BRIDGE_SCHEMA`` below (values in
``config/bridge_px4.yaml`` and ``config/bridge_ardupilot.yaml``).

- In: the controller's next-step attitude (``controller/attitude_target``) and body
  rates (``controller/rate_target``), and thrust (``command/thrust``, when
  ``thrust_source`` is 'topic'; else ``hover_thrust``).
- Out to the autopilot: SET_ATTITUDE_TARGET at ``rate_hz`` while the setpoints are
  fresher than ``setpoint_timeout``; nothing otherwise, so that the autopilot's own
  offboard-loss failsafe acts instead of a stale command being repeated.
- ``managed: true`` makes it a lifecycle node (``flmpc_ros.ros.lifecycle``): configure
  opens the link (heartbeats, stream requests, TIMESYNC, telemetry read but not
  published); only while active are the stream sent and the topics published;
  deactivate stops the stream at once, so that the autopilot's offboard-loss failsafe
  acts; cleanup closes the link. ``managed: false`` (the default) starts active, with no
  lifecycle services.
- Out to ROS: ``autopilot/imu`` (sensor_msgs/Imu, REP 103) from ATTITUDE_QUATERNION
  (ATTITUDE when no quaternion arrives; specific force from HIGHRES_IMU when fresh),
  ``autopilot/attitude_target`` (the ATTITUDE_TARGET echo), ``autopilot/link_latency``
  (std_msgs/Float32, s: the one-way link latency, half the median TIMESYNC round trip,
  or ``fallback_link_latency_s`` while the autopilot answers no TIMESYNC; published
  every TIMESYNC period), ``autopilot/engaged`` (std_msgs/Bool, latched, on each change:
  streaming to an autopilot whose HEARTBEAT says armed and in its offboard mode) and
  ``/diagnostics`` (which report the latency and its source).
"""

import math
import statistics
import sys
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from flmpc_ros.core.config import config_dir, ParamSpec, read_parameter_file, Settings
from flmpc_ros.ros import lifecycle, topics
from flmpc_ros.ros.choices import AUTOPILOTS, MASK_MODES
from flmpc_ros.ros.messages import imu_message, quaternion_xyzw, set_xyzw, vector_xyz
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main
from flmpc_ros.ros.params import declare_schema, RuntimeParameters
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from msg_bridge import encode
from msg_bridge.link import EchoRoundTrip, LinkSettings, load_signing_key, MavlinkLink
from msg_bridge.link import StreamSpec
from msg_bridge.setpoints import (DIAGNOSTICS_PERIOD_S, GatedStream, prefixed_rates, RateMeter,
                                  SETPOINT_TIMEOUT_SPEC, SetpointCache, SetpointInputs, Stamped,
                                  StreamGate, THRUST_SOURCE_SPEC, ThrustInput, WARN_THROTTLE_S)
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float32

NODE_NAME = 'mavlink_bridge'
SITL_CONNECTIONS = {'px4': 'udpin:127.0.0.1:14540', 'ardupilot': 'tcp:127.0.0.1:5760'}
OFFBOARD_MODES = {'px4': ('OFFBOARD',), 'ardupilot': ('GUIDED', 'GUIDED_NOGPS')}
AUTOPILOT_IDS = {'px4': 12, 'ardupilot': 3}  # MAV_AUTOPILOT_PX4, MAV_AUTOPILOT_ARDUPILOTMEGA
ATTITUDE_FALLBACK_S = 0.5   # ATTITUDE is used when no ATTITUDE_QUATERNION came for this long
ACCEL_FRESH_S = 0.2         # HIGHRES_IMU older than this is not put into the Imu message
LINK_LATENCY_PERIOD_S = 1.0  # how often the latency is published when TIMESYNC is off

BRIDGE_SCHEMA = (
    ParamSpec('autopilot', 'str', '-', 'which autopilot is at the other end',
              choices=AUTOPILOTS),
    ParamSpec('connection', 'str', '-',
              'pymavlink connection string (udpin:HOST:PORT, tcp:HOST:PORT, ...); '
              "empty: the autopilot's SITL default"),
    ParamSpec('dialect', 'str', '-', 'MAVLink 2 dialect', choices=('common', 'ardupilotmega')),
    ParamSpec('source_system', 'int', '-', "own system id; 0: the autopilot's", 0, 255),
    ParamSpec('source_component', 'int', '-', 'own component id (191: onboard computer)',
              1, 255),
    ParamSpec('target_system', 'int', '-', 'autopilot system id; 0: adopt from its heartbeat',
              0, 255),
    ParamSpec('target_component', 'int', '-',
              'autopilot component id; 0: adopt from its heartbeat', 0, 255),
    ParamSpec('rate_hz', 'float', 'Hz', 'SET_ATTITUDE_TARGET stream rate (PX4 needs > 2)',
              2.0, 500.0, low_open=True),
    ParamSpec('mask_mode', 'str', '-', 'which setpoint fields are sent',
              choices=MASK_MODES),
    THRUST_SOURCE_SPEC,
    ParamSpec('hover_thrust', 'float', '-', 'thrust sent when thrust_source is parameter',
              0.0, 1.0),
    ParamSpec('thrust_scaling', 'float', '-', 'factor on the thrust before clamping to [0, 1]',
              0.0, 10.0),
    SETPOINT_TIMEOUT_SPEC,
    ParamSpec('state_timeout', 'float', 's',
              'no attitude from the autopilot for this long stops the stream',
              0.0, 10.0, low_open=True),
    ParamSpec('telemetry_rate_hz', 'float', 'Hz',
              'requested rate of ATTITUDE_QUATERNION, ATTITUDE and HIGHRES_IMU',
              0.0, 1000.0, low_open=True),
    ParamSpec('target_echo_rate_hz', 'float', 'Hz',
              'requested rate of ATTITUDE_TARGET; 0: not requested', 0.0, 100.0),
    ParamSpec('request_highres_imu', 'bool', '-', 'ask for HIGHRES_IMU (optional stream)'),
    ParamSpec('heartbeat_timeout', 'float', 's',
              'no autopilot heartbeat for this long: link lost, reconnect', 0.0, 60.0,
              low_open=True),
    ParamSpec('reconnect_min', 'float', 's', 'first reconnect backoff', 0.0, 60.0,
              low_open=True),
    ParamSpec('reconnect_max', 'float', 's', 'largest reconnect backoff', 0.0, 600.0,
              low_open=True),
    ParamSpec('poll_rate_hz', 'float', 'Hz', 'how often the link is read',
              0.0, 2000.0, low_open=True),
    ParamSpec('signing_key_file', 'str', '-',
              'MAVLink 2 signing key file (64 hex digits, 32 bytes or a passphrase); '
              'empty: no signing'),
    ParamSpec('signing_required', 'bool', '-',
              'drop (and count) unsigned or badly signed incoming messages'),
    ParamSpec('timesync_rate_hz', 'float', 'Hz',
              'TIMESYNC requests that measure the link round trip; 0: none', 0.0, 50.0),
    ParamSpec('fallback_link_latency_s', 'float', 's',
              'one-way link latency published while no TIMESYNC round trip is measured',
              0.0, 1.0),
    ParamSpec('frame_id', 'str', '-', 'frame_id of the Imu messages (body FLU)'),
    ParamSpec('reliable_state', 'bool', '-',
              'reliable QoS on autopilot/imu (lockstep); false: sensor-data QoS'),
    ParamSpec('managed', 'bool', '-',
              'a lifecycle node: the link opens on configure, the stream and the topics run '
              'only while active'),
)


def check_bridge_settings(settings: Settings) -> None:
    """Cross-parameter rules that a single range cannot express."""
    if settings['reconnect_min'] > settings['reconnect_max']:
        raise ValueError(f"reconnect_min ({settings['reconnect_min']} s) must not exceed "
                         f"reconnect_max ({settings['reconnect_max']} s)")
    if settings['signing_required'] and not settings['signing_key_file']:
        raise ValueError('signing_required needs a signing_key_file')


def shipped_defaults(autopilot: str) -> dict:
    """Return the values of config/bridge_<autopilot>.yaml, the node's defaults."""
    values = read_parameter_file(config_dir() / f'bridge_{autopilot}.yaml', NODE_NAME)
    return {spec.name: values[spec.name] for spec in BRIDGE_SCHEMA if spec.name in values}


def stream_specs(settings: Settings):
    """Return the messages to request; only the attitude ones are required."""
    rate = settings['telemetry_rate_hz']
    specs = [StreamSpec(31, 'ATTITUDE_QUATERNION', rate), StreamSpec(30, 'ATTITUDE', rate)]
    if settings['request_highres_imu']:
        specs.append(StreamSpec(105, 'HIGHRES_IMU', rate, required=False))
    if settings['target_echo_rate_hz'] > 0.0:
        specs.append(StreamSpec(83, 'ATTITUDE_TARGET', settings['target_echo_rate_hz'],
                                required=False))
    return tuple(specs)


def link_settings(settings: Settings) -> LinkSettings:
    """Translate the node's parameters to the link's settings."""
    key_file = settings['signing_key_file']
    return LinkSettings(
        connection=settings['connection'] or SITL_CONNECTIONS[settings['autopilot']],
        source_system=settings['source_system'],
        source_component=settings['source_component'],
        target_system=settings['target_system'],
        target_component=settings['target_component'],
        heartbeat_timeout=settings['heartbeat_timeout'],
        reconnect_min=settings['reconnect_min'],
        reconnect_max=settings['reconnect_max'],
        signing_key=load_signing_key(key_file) if key_file else None,
        signing_required=settings['signing_required'],
        streams=stream_specs(settings),
        dialect=settings['dialect'],
        timesync_period_s=(1.0 / settings['timesync_rate_hz']
                           if settings['timesync_rate_hz'] > 0.0 else 0.0))


def link_latency(measured: Optional[float], fallback: float):
    """Return (one-way latency in s, its source): the measured one, else the fallback."""
    if measured is not None and math.isfinite(measured):
        return float(measured), 'timesync'
    return float(fallback), 'parameter'


class MavlinkSetpoints(SetpointCache):
    """The controller's latest setpoints, and the SET_ATTITUDE_TARGET fields they give."""

    def __init__(self, settings):
        self.mask_mode = settings['mask_mode']
        needed = [name for name, used in (('attitude', encode.uses_attitude(self.mask_mode)),
                                          ('rates', encode.uses_rates(self.mask_mode)))
                  if used]
        super().__init__(needed, settings['setpoint_timeout'], ThrustInput(
            settings['thrust_source'] == 'topic', settings['hover_thrust'],
            settings['thrust_scaling']))

    def fields(self, thrust: float) -> encode.AttitudeTargetFields:
        """Return the SET_ATTITUDE_TARGET fields of the latest setpoints and ``thrust``."""
        attitude = self.attitude.value if self.attitude is not None else None
        rates = self.rates.value if self.rates is not None else None
        return encode.attitude_target_fields(self.mask_mode, attitude, rates, thrust)


PARAMETER_SCHEMA = BRIDGE_SCHEMA
# taken at run time: what the stream carries and how fast; the link, the ids, the
# telemetry requests and the topics are set up once, so the others are read at start-up
SETPOINT_PARAMETERS = ('mask_mode', 'hover_thrust', 'thrust_scaling', 'setpoint_timeout')
LIVE_PARAMETERS = (*SETPOINT_PARAMETERS, 'rate_hz', 'frame_id', 'fallback_link_latency_s')


class MavlinkBridge(SetpointInputs, GatedStream, lifecycle.ManagedNode, Node):
    """ROS 2 adapter around ``MavlinkLink``; see the module docstring."""

    def __init__(self, **kwargs):
        Node.__init__(self, NODE_NAME, **kwargs)
        self.settings = self._declare_parameters()
        self.managed = self.settings['managed']
        self.active = not self.managed  # unmanaged: streams from the start, as always
        self.link: Optional[MavlinkLink] = None  # opened on configure (unmanaged: now)
        self.setpoints = MavlinkSetpoints(self.settings)
        self.counts = dict.fromkeys((
            'sent', 'imu_published', 'echo_published', 'rejected_setpoints',
            'rejected_telemetry', 'thrust_clamped', 'not_sent_invalid', 'latency_published',
            'engaged_published', 'rejected_controller_status'), 0)
        self.gate = StreamGate(self.settings['state_timeout'], self.settings['setpoint_timeout'])
        self._state_at: Optional[float] = None   # when the last attitude became autopilot/imu
        self.sent_meter = RateMeter(time.monotonic())
        self.echo_round_trip = EchoRoundTrip()
        self._echo_sends_attitude = encode.uses_attitude(self.settings['mask_mode'])
        # the setpoint's age when each message left, over one diagnostics period
        self._sent_ages = []
        self.streaming = False
        self.not_streaming_reason = 'starting'
        self._last_quaternion_at = -math.inf
        self._accel: Optional[Stamped] = None
        self._stream_timer = None
        summary = (f"{self.settings['autopilot']} on {link_settings(self.settings).connection}, "
                   f"{self.settings['mask_mode']} at {self.settings['rate_hz']:g} Hz")
        self.start(self.managed, summary)

    # ----- lifecycle (managed: true; configure opens the link: lifecycle.ManagedNode) ---

    def _after_deactivate(self) -> None:
        self._update_engaged()  # while the publisher still publishes

    def _tear_down(self) -> None:
        """Destroy what configure created and close the link."""
        self._stop_stream()
        self._destroy_kept()
        self._stream_timer = None
        if self.link is not None:
            self.link.close()
        self.link = None

    # ----- set-up -------------------------------------------------------------------------

    def _declare_parameters(self) -> Settings:
        autopilot_spec = BRIDGE_SCHEMA[0]
        autopilot = declare_schema(self, (autopilot_spec,), {'autopilot': 'px4'})['autopilot']
        autopilot_spec.validate(autopilot)
        defaults = shipped_defaults(autopilot)
        values = declare_schema(self, BRIDGE_SCHEMA[1:], defaults, live=LIVE_PARAMETERS)
        values['autopilot'] = autopilot
        settings = Settings(BRIDGE_SCHEMA, values, check_bridge_settings)
        self._runtime_parameters = RuntimeParameters(
            self, BRIDGE_SCHEMA, settings, LIVE_PARAMETERS, apply=self._apply_parameters)
        return settings

    def _apply_parameters(self, old, new, changed, _):
        """Take a run-time change: RuntimeParameters validated it."""
        self.settings = new
        if changed & set(SETPOINT_PARAMETERS):
            # the latest setpoints carry over: the stream goes on with the new fields
            previous, self.setpoints = self.setpoints, MavlinkSetpoints(new)
            for name in ('attitude', 'rates', 'thrust'):
                setattr(self.setpoints, name, getattr(previous, name, None))
            self._echo_sends_attitude = encode.uses_attitude(new['mask_mode'])
        if 'rate_hz' in changed and self._stream_timer is not None:
            self._stream_timer.timer_period_ns = round(1e9 / new['rate_hz'])

    def _configure(self) -> None:
        """Open the link and create every publisher, subscription and timer."""
        self.link = MavlinkLink(link_settings(self.settings))
        reliable = self.settings['reliable_state']
        self.imu_pub = self.make_publisher(
            Imu, topics.AUTOPILOT_IMU, topics.qos(topics.AUTOPILOT_IMU, reliable_state=reliable))
        self.echo_pub = self.make_publisher(
            QuaternionStamped, topics.AUTOPILOT_TARGET_ECHO,
            topics.qos(topics.AUTOPILOT_TARGET_ECHO))
        self.diagnostics_pub = self.make_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, topics.qos(topics.DIAGNOSTICS))
        self.latency_pub = self.make_publisher(
            Float32, topics.AUTOPILOT_LINK_LATENCY, topics.qos(topics.AUTOPILOT_LINK_LATENCY))
        self.engaged_pub = self.make_publisher(
            Bool, topics.AUTOPILOT_ENGAGED, topics.qos(topics.AUTOPILOT_ENGAGED))
        self.engaged = None
        self._subscription(QuaternionStamped, topics.ATTITUDE_TARGET,
                           self._on_attitude_target, topics.qos(topics.ATTITUDE_TARGET))
        self._subscription(Vector3Stamped, topics.RATE_TARGET, self._on_rate_target,
                           topics.qos(topics.RATE_TARGET))
        self._subscribe_thrust_and_status()
        self._timer(1.0 / self.settings['poll_rate_hz'], self._on_poll)
        self._stream_timer = self._timer(1.0 / self.settings['rate_hz'], self._on_stream)
        self._timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        timesync_hz = self.settings['timesync_rate_hz']
        self._timer(1.0 / timesync_hz if timesync_hz > 0.0 else LINK_LATENCY_PERIOD_S,
                    self._publish_link_latency)

    # ----- setpoints from the controller --------------------------------------------------

    # Two parameters: rclpy passes the message info, whose source timestamp ages a setpoint.
    def _on_attitude_target(self, msg: QuaternionStamped, info) -> None:
        try:
            encode.attitude_target_fields('attitude', quaternion_xyzw(msg.quaternion))
        except ValueError as error:
            self._reject_setpoint('attitude setpoint', error)
            return
        self.setpoints.attitude = self.setpoints.arrival(quaternion_xyzw(msg.quaternion), info)

    def _on_rate_target(self, msg: Vector3Stamped, info) -> None:
        try:
            encode.attitude_target_fields('rates', rates_flu=vector_xyz(msg.vector))
        except ValueError as error:
            self._reject_setpoint('rate setpoint', error)
            return
        self.setpoints.rates = self.setpoints.arrival(vector_xyz(msg.vector), info)

    # ----- the stream to the autopilot ----------------------------------------------------

    def _on_stream(self) -> None:
        reason = self._stream_blocker()
        self.streaming = not reason
        self.not_streaming_reason = reason
        if reason:
            return
        message = self._setpoint_message()
        if message is not None and self.link.send(message):
            now = time.monotonic()
            self.counts['sent'] += 1
            self.sent_meter.count('SET_ATTITUDE_TARGET')
            self._sent_ages.append(self.setpoints.age(now))
            self.echo_round_trip.sent(self._echoed_fields(message), now)

    def _stream_blocker(self) -> str:
        if not self.active:
            return 'inactive (lifecycle)'
        if not self.link.ready:
            return 'no autopilot heartbeat'
        now = time.monotonic()
        return self._gate_blocker(now, self.state_age(now))

    def state_age(self, now: float) -> float:
        """Age (s) of the autopilot's last attitude, from its arrival (inf: none yet)."""
        return math.inf if self._state_at is None else now - self._state_at

    def _setpoint_message(self):
        try:
            fields = self.setpoints.fields(self._thrust_command())
        except ValueError as error:  # never send a non-finite or invalid value
            self._not_sent(error)
            return None
        target_system, target_component = self.link.target
        return encode.set_attitude_target_message(
            self.link.mav, fields, self.link.time_boot_ms(), target_system, target_component)

    def _update_engaged(self) -> None:
        """
        Publish ``autopilot/engaged`` on each change.

        Engaged: streaming to an autopilot armed in its offboard mode (HEARTBEAT), so the
        controller builds on nothing the autopilot did not fly.
        """
        link = self.link
        engaged = bool(self.active and link.ready and link.armed
                       and link.flight_mode in OFFBOARD_MODES[self.settings['autopilot']])
        if engaged == self.engaged:
            return
        self.engaged = engaged
        self.engaged_pub.publish(Bool(data=engaged))
        self.counts['engaged_published'] += 1

    # ----- telemetry from the autopilot ---------------------------------------------------

    def _on_poll(self) -> None:
        self.link.service()
        for msg in self.link.poll():
            handler = self._TELEMETRY.get(msg.get_type())
            if handler is None:
                continue
            try:
                handler(self, msg)
            except ValueError as error:
                self.counts['rejected_telemetry'] += 1
                self.get_logger().warning(f'rejected {msg.get_type()}: {error}',
                                          throttle_duration_sec=WARN_THROTTLE_S)
        self._update_engaged()  # after this poll's HEARTBEAT, if one came

    def _on_attitude_quaternion(self, msg) -> None:
        reading = encode.imu_from_attitude_quaternion(msg)
        self._last_quaternion_at = time.monotonic()
        self._publish_imu(reading)

    def _on_attitude(self, msg) -> None:
        if time.monotonic() - self._last_quaternion_at < ATTITUDE_FALLBACK_S:
            return
        self._publish_imu(encode.imu_from_attitude(msg))

    def _on_highres_imu(self, msg) -> None:
        self._accel = Stamped(encode.acceleration_from_highres_imu(msg), time.monotonic())

    def _echoed_fields(self, msg):
        """Return the fields an echo is matched on: those the mask sends."""
        if self._echo_sends_attitude:
            return tuple(msg.q)
        return msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate

    def _on_attitude_target_echo(self, msg) -> None:
        self.echo_round_trip.echo(self._echoed_fields(msg), time.monotonic())
        echo = encode.echo_from_attitude_target(msg)
        if echo.orientation_xyzw is None:
            return
        out = QuaternionStamped()
        out.header.stamp = self.get_clock().now().to_msg()
        out.header.frame_id = topics.WORLD_FRAME_ID
        set_xyzw(out.quaternion, echo.orientation_xyzw)
        self.echo_pub.publish(out)
        self.counts['echo_published'] += 1

    _TELEMETRY = {
        'ATTITUDE_QUATERNION': _on_attitude_quaternion,
        'ATTITUDE': _on_attitude,
        'HIGHRES_IMU': _on_highres_imu,
        'ATTITUDE_TARGET': _on_attitude_target_echo,
    }

    def _publish_imu(self, reading: encode.ImuReading) -> None:
        accel = self._accel
        fresh = accel is not None and time.monotonic() - accel.received <= ACCEL_FRESH_S
        msg = imu_message(self.get_clock().now().to_msg(), self.settings['frame_id'],
                          reading.orientation_xyzw, reading.angular_velocity_flu,
                          accel.value if fresh else None)
        self.imu_pub.publish(msg)
        self._state_at = time.monotonic()
        self.counts['imu_published'] += 1

    # ----- link latency -------------------------------------------------------------------

    def link_latency(self, now: float):
        """Return (one-way latency in s, source 'timesync' or 'parameter')."""
        return link_latency(self.link.latency.one_way_s(now),
                            self.settings['fallback_link_latency_s'])

    def _publish_link_latency(self) -> None:
        latency, _ = self.link_latency(time.monotonic())
        self.latency_pub.publish(Float32(data=latency))
        self.counts['latency_published'] += 1

    # ----- diagnostics --------------------------------------------------------------------

    def _level_and_message(self):
        link = self.link
        if not link.connected:
            return DiagnosticStatus.ERROR, f'not connected: {link.last_error}'
        if not link.ready:
            return DiagnosticStatus.ERROR, 'no heartbeat from the autopilot'
        failed = [r.spec.name for r in link.requests
                  if r.spec.required and r.done and r.state != 'accepted']
        if failed:
            return DiagnosticStatus.ERROR, 'stream request failed: ' + ', '.join(failed)
        autopilot = self.settings['autopilot']
        if link.autopilot_type != AUTOPILOT_IDS[autopilot]:
            return DiagnosticStatus.WARN, f'heartbeat is not from {autopilot}'
        if not self.streaming:
            return DiagnosticStatus.WARN, f'not streaming: {self.not_streaming_reason}'
        if link.flight_mode not in OFFBOARD_MODES[autopilot]:
            modes = ' or '.join(OFFBOARD_MODES[autopilot])
            return DiagnosticStatus.WARN, f'streaming; mode {link.flight_mode}, not {modes}'
        if not link.armed:
            return DiagnosticStatus.WARN, f'streaming in {link.flight_mode}; disarmed'
        return DiagnosticStatus.OK, f'streaming in {link.flight_mode}, armed'

    def _diagnostic_values(self) -> dict:
        now = time.monotonic()
        link = self.link
        age = link.heartbeat_age(now)
        stats = link.stats()
        requests = stats.pop('stream_requests')
        latency, source = self.link_latency(now)
        round_trip = link.latency.round_trip_s(now)
        sent_ages, self._sent_ages = self._sent_ages, []
        echo_round_trips = self.echo_round_trip.round_trips()
        autopilot = self.settings['autopilot']
        values = {
            'connection': link.settings.connection,
            'connected': link.connected,
            'target': '' if link.target is None else '%d/%d' % link.target,
            'flight_mode': link.flight_mode,
            'armed': 'unknown' if link.armed is None else link.armed,
            'accepting_mode': link.flight_mode in OFFBOARD_MODES[autopilot],
            'accepting_modes': ' '.join(OFFBOARD_MODES[autopilot]),
            'heartbeat_age_s': 'none' if age is None else f'{age:.3f}',
            'streaming': self.streaming,
            'not_streaming_reason': self.not_streaming_reason,
            'state_age_s': f'{self.state_age(now):.3f}',
            'setpoint_age_at_send_s': f'{sent_ages[-1]:.4f}' if sent_ages else 'none',
            'setpoint_age_at_send_max_s': f'{max(sent_ages):.4f}' if sent_ages else 'none',
            'echo_round_trip_s': (f'{statistics.median(echo_round_trips):.4f}'
                                  if echo_round_trips else 'none'),
            'echo_round_trip_max_s': (f'{max(echo_round_trips):.4f}'
                                      if echo_round_trips else 'none'),
            'echo_matched': self.echo_round_trip.matched,
            'echo_ambiguous': self.echo_round_trip.ambiguous,
            'echo_unmatched': self.echo_round_trip.unmatched,
            'link_latency_s': f'{latency:.4f}',
            'link_latency_source': source,
            'link_round_trip_s': 'none' if round_trip is None else f'{round_trip:.4f}',
            'timesync_round_trips': link.latency.samples,
            **prefixed_rates('sent_rate_hz', self.sent_meter.take_rates(now)),
            **prefixed_rates('rx_rate_hz', link.rx.take_rates(now)),
            **{f'stream_request.{k}': v for k, v in requests.items()},
            **self.counts,
            **self.gate.diagnostic_values(),
            **self._setpoint_values(now),
            **stats,
            'last_error': link.last_error,
        }
        return values

    def _publish_diagnostics(self) -> None:
        self._publish_report('MAVLink link', self.link.settings.connection,
                             self._level_and_message(), self._diagnostic_values())

    def destroy_node(self):
        if self.link is not None:
            self.link.close()
        return super().destroy_node()


def main(args=None) -> int:
    """Run the node until Ctrl-C; exit 2 on invalid parameters."""
    return run_node_main(MavlinkBridge, NODE_NAME, args, NODE_HELP)


def _help_parameters():
    """BRIDGE_SCHEMA's rows with config/bridge_px4.yaml's values (ArduPilot: its file)."""
    defaults = {'autopilot': 'px4', **shipped_defaults('px4')}
    return [(spec, defaults[spec.name]) for spec in BRIDGE_SCHEMA]


NODE_HELP = NodeHelp(
    description=("flmpc_ros MAVLink bridge: streams the controller's targets "
                 f'({topics.ATTITUDE_TARGET}, {topics.RATE_TARGET}) to a PX4 or ArduPilot as '
                 f'SET_ATTITUDE_TARGET; publishes {topics.AUTOPILOT_IMU}, '
                 f'{topics.AUTOPILOT_ENGAGED}, {topics.AUTOPILOT_LINK_LATENCY} and '
                 f'{topics.DIAGNOSTICS}.'),
    example='--ros-args --params-file config/bridge_px4.yaml',
    parameters=_help_parameters)

if __name__ == '__main__':
    sys.exit(main())
