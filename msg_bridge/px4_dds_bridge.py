"""
The ``px4_dds_bridge`` node: the controller's torque law flown on PX4 over uXRCE-DDS.

No MAVLink: PX4's own ROS 2 interface (``/fmu/in/...``, ``/fmu/out/...``, px4_msgs).
Conversions are ``msg_bridge.px4_encode`` (frames through ``flmpc_ros.ros.frames``),
topic names and QoS ``flmpc_ros.ros.topics`` (``px4_topic``, ``px4_qos``), parameters
``PX4_DDS_SCHEMA`` below (values in ``config/px4_dds_bridge.yaml``). It imports whichever
``px4_msgs`` is installed: a user's real one, or the stand-in of interfaces/; without one
it exits 2 saying what to install. The topic names are those of PX4 ``px4_version``
(1.15, 1.16, 1.17, or ``auto``: read from the graph; ``msg_bridge.px4_state``).

- In from the controller: ``command/torque`` (mode thrust_and_torque), the next-step
  rates ``controller/rate_target`` (body_rate) or attitude ``controller/attitude_target``
  (attitude), and thrust from ``hover_thrust`` or ``command/thrust`` (normalized, or
  newton through ``hover_thrust`` / ``hover_thrust_n``).
- Out to PX4: OffboardControlMode at ``stream_rate_hz`` with the mode's flag, and each
  controller output as it comes (VehicleTorqueSetpoint + VehicleThrustSetpoint,
  VehicleRatesSetpoint or VehicleAttitudeSetpoint), stamped in PX4's microseconds
  (``Px4TimeBase``) with ``timestamp_sample`` of the PX4 state the output answers. Both
  bridges' rule (``setpoints.StreamGate``): nothing goes out, OffboardControlMode
  included, unless PX4's state is fresh (``state_timeout``), ``controller/status`` says
  the controller controls on a fresh state, and its outputs are fresh
  (``setpoint_timeout``); PX4's offboard-loss failsafe then acts, never zero torque.
- Out to ROS: ``autopilot/imu`` (sensor_msgs/Imu, REP 103), one per state sample of
  ``state_source`` (default vehicle_odometry, which stock PX4 publishes); ``autopilot/engaged``
  (std_msgs/Bool, latched, on each change) true while PX4 is armed in offboard, so the
  controller builds nothing on an output PX4 does not apply; and ``/diagnostics`` with
  VehicleStatus's nav state, arming state and whether offboard is active.
- Services: ``px4/arm_offboard`` and ``px4/disarm`` (std_srvs/Trigger). The node never
  arms or switches mode by itself.
- ``managed: true``: a lifecycle node (``flmpc_ros.ros.lifecycle``); inactive, it sends
  nothing to PX4.

Garbage in (non-finite or zero-norm quaternions, non-finite vectors, PX4 samples older
than ``state_timeout`` or going back in time) is dropped and counted.
"""

import sys
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from flmpc_ros.core.config import config_dir, ParamSpec, read_parameter_file, Settings
from flmpc_ros.ros import lifecycle, topics
from flmpc_ros.ros.choices import PX4_DDS_MODES
from flmpc_ros.ros.messages import quaternion_xyzw, stamp_ns
from flmpc_ros.ros.messages import vector_xyz
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main
from flmpc_ros.ros.params import declare_schema, RuntimeParameters
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
from msg_bridge import px4_encode, px4_topics
from msg_bridge.px4_state import Px4Release, Px4StateInput, STATE_COUNTS
from msg_bridge.setpoints import (DIAGNOSTICS_PERIOD_S, GatedStream, prefixed_rates, RateMeter,
                                  SETPOINT_TIMEOUT_SPEC, SetpointCache, SetpointInputs, StreamGate,
                                  THRUST_SOURCE_SPEC, ThrustInput)
try:
    from px4_msgs.msg import OffboardControlMode, VehicleAttitudeSetpoint, VehicleCommand
    from px4_msgs.msg import VehicleRatesSetpoint, VehicleStatus, VehicleThrustSetpoint
    from px4_msgs.msg import VehicleTorqueSetpoint
except ImportError as missing:   # main() says what to install; nothing below runs
    PX4_MSGS_MISSING: Optional[ImportError] = missing
else:
    PX4_MSGS_MISSING = None
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

NODE_NAME = 'px4_dds_bridge'
INSTALL_PX4_MSGS = ("px4_dds_bridge needs px4_msgs: build PX4's px4_msgs at your firmware's "
                    'release branch (e.g. release/1.16) in your workspace and source it, or '
                    "run this repository's scripts/env.sh for its stand-in (interfaces/)")
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6.0   # PX4's custom main mode number of offboard
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
NAMESPACE_CHARACTERS = set('abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_/')

PX4_DDS_SCHEMA = (
    ParamSpec('mode', 'str', '-', 'what PX4 gets: normalized torque, body rates or attitude',
              choices=PX4_DDS_MODES),
    ParamSpec('px4_namespace', 'str', '-',
              "PX4's PX4_UXRCE_DDS_NS: '' for /fmu/..., e.g. px4_1 for /px4_1/fmu/..."),
    ParamSpec('px4_version', 'str', '-',
              'PX4 release whose topic names to use; auto: read them from the graph',
              choices=px4_topics.VERSION_CHOICES),
    ParamSpec('state_source', 'str', '-',
              'the vehicle state: odometry (vehicle_odometry), attitude_sensor_combined or '
              'attitude_angular_velocity (needs vehicle_angular_velocity enabled in PX4)',
              choices=tuple(px4_topics.STATE_SOURCES)),
    ParamSpec('managed', 'bool', '-',
              'a lifecycle node: unconfigured until configured, streams only when active'),
    ParamSpec('stream_rate_hz', 'float', 'Hz', 'OffboardControlMode rate (PX4 needs > 2)',
              10.0, 500.0),
    ParamSpec('torque_max_nm', 'float_array', 'N*m',
              "body torque (x, y, z) that PX4's normalized +-1 stands for", 0.0, 100.0,
              low_open=True, length=3),
    THRUST_SOURCE_SPEC,
    ParamSpec('thrust_units', 'str', '-',
              'units of command/thrust: normalized [0, 1], or newton (x hover_thrust / '
              'hover_thrust_n)', choices=('normalized', 'newton')),
    ParamSpec('hover_thrust', 'float', '-', 'normalized thrust at hover (PX4: MPC_THR_HOVER)',
              0.0, 1.0),
    ParamSpec('hover_thrust_n', 'float', 'N', 'thrust at hover (mass x g)', 0.0, 10000.0,
              low_open=True),
    SETPOINT_TIMEOUT_SPEC,
    ParamSpec('state_timeout', 'float', 's',
              'older PX4 samples are dropped; no newer state: the stream stops',
              0.0, 10.0, low_open=True),
    ParamSpec('attitude_pairing_s', 'float', 's',
              'largest skew of the attitude and rate samples put into one Imu', 0.0, 1.0,
              low_open=True),
    ParamSpec('target_system', 'int', '-', "PX4's system id (MAV_SYS_ID)", 1, 255),
    ParamSpec('target_component', 'int', '-', "PX4's component id", 1, 255),
    ParamSpec('source_system', 'int', '-', 'own system id in VehicleCommand', 1, 255),
    ParamSpec('source_component', 'int', '-', 'own component id in VehicleCommand', 1, 65535),
    ParamSpec('frame_id', 'str', '-', 'frame_id of the Imu messages (body FLU)'),
    ParamSpec('reliable_state', 'bool', '-',
              'reliable QoS on autopilot/imu; false: sensor-data QoS'),
)


def check_px4_dds_settings(settings: Settings) -> None:
    """Cross-parameter and text rules that a single range cannot express."""
    namespace = settings['px4_namespace']
    if not set(namespace) <= NAMESPACE_CHARACTERS or '//' in namespace or \
            namespace[:1].isdigit():
        raise ValueError(f'px4_namespace {namespace!r} is not a ROS namespace '
                         '(letters, digits, _ and /, not starting with a digit)')
    if settings['thrust_units'] == 'newton' and settings['thrust_source'] != 'topic':
        raise ValueError('thrust_units newton needs thrust_source topic')


def shipped_defaults() -> dict:
    """Return the values of config/px4_dds_bridge.yaml, the node's defaults."""
    values = read_parameter_file(config_dir() / 'px4_dds_bridge.yaml', NODE_NAME)
    return {spec.name: values[spec.name] for spec in PX4_DDS_SCHEMA}


def px4_setpoints(settings: Settings) -> SetpointCache:
    """Return the cache of the controller's outputs that ``settings['mode']`` streams."""
    newton = settings['thrust_units'] == 'newton'
    scaling = (px4_encode.newton_scaling(settings['hover_thrust'], settings['hover_thrust_n'])
               if newton else 1.0)
    return SetpointCache((OUTPUTS[settings['mode']].setpoint,), settings['setpoint_timeout'],
                         ThrustInput(settings['thrust_source'] == 'topic',
                                     settings['hover_thrust'], scaling))


class TorqueOutput:
    """thrust_and_torque: command/torque -> VehicleTorqueSetpoint + VehicleThrustSetpoint."""

    mode = 'thrust_and_torque'
    setpoint, what = 'torque', 'torque'
    offboard_flags = px4_encode.offboard_flags(mode)
    input_type, input_topic = WrenchStamped, topics.TORQUE_COMMAND

    def __init__(self, bridge: 'Px4DdsBridge'):
        self.bridge = bridge
        self.torque_pub = bridge._px4_publisher(VehicleTorqueSetpoint,
                                                topics.PX4_TORQUE_SETPOINT)
        self.thrust_pub = bridge._px4_publisher(VehicleThrustSetpoint,
                                                topics.PX4_THRUST_SETPOINT)

    def convert(self, msg: WrenchStamped):
        """Return ((normalized torque, clamped?), the stamp of the state it answers)."""
        torque = px4_encode.normalized_torque(vector_xyz(msg.wrench.torque),
                                              self.bridge.settings['torque_max_nm'])
        return torque, stamp_ns(msg.header.stamp)

    def publish(self, value, timestamp: int, thrust_body) -> None:
        (xyz, clamped), answered_ns = value
        bridge = self.bridge
        sample = bridge.samples.sample_for(answered_ns)
        if sample is None:
            bridge.counts['unknown_setpoint_stamp'] += 1
            sample = timestamp
        if clamped:
            bridge.counts['torque_clamped'] += 1
        self.torque_pub.publish(VehicleTorqueSetpoint(
            timestamp=timestamp, timestamp_sample=sample, xyz=xyz))
        self.thrust_pub.publish(VehicleThrustSetpoint(
            timestamp=timestamp, timestamp_sample=sample, xyz=thrust_body))


class RatesOutput:
    """body_rate: controller/rate_target -> VehicleRatesSetpoint."""

    mode = 'body_rate'
    setpoint, what = 'rates', 'rate setpoint'
    offboard_flags = px4_encode.offboard_flags(mode)
    input_type, input_topic = Vector3Stamped, topics.RATE_TARGET

    def __init__(self, bridge: 'Px4DdsBridge'):
        self.rates_pub = bridge._px4_publisher(VehicleRatesSetpoint, topics.PX4_RATES_SETPOINT)

    def convert(self, msg: Vector3Stamped):
        """Return the roll, pitch, yaw (FRD) of VehicleRatesSetpoint."""
        return px4_encode.rates_setpoint_fields(vector_xyz(msg.vector))

    def publish(self, value, timestamp: int, thrust_body) -> None:
        roll, pitch, yaw = value
        self.rates_pub.publish(VehicleRatesSetpoint(
            timestamp=timestamp, roll=roll, pitch=pitch, yaw=yaw, thrust_body=thrust_body))


class AttitudeOutput:
    """attitude: controller/attitude_target -> VehicleAttitudeSetpoint."""

    mode = 'attitude'
    setpoint, what = 'attitude', 'attitude setpoint'
    offboard_flags = px4_encode.offboard_flags(mode)
    input_type, input_topic = QuaternionStamped, topics.ATTITUDE_TARGET

    def __init__(self, bridge: 'Px4DdsBridge'):
        self.attitude_pub = bridge._px4_publisher(VehicleAttitudeSetpoint,
                                                  topics.PX4_ATTITUDE_SETPOINT)
        self.fields = tuple(VehicleAttitudeSetpoint.get_fields_and_field_types())

    def convert(self, msg: QuaternionStamped):
        """Return the attitude fields (NED/FRD) of VehicleAttitudeSetpoint."""
        return px4_encode.attitude_setpoint_fields(quaternion_xyzw(msg.quaternion))

    def publish(self, fields, timestamp: int, thrust_body) -> None:
        # v1.15's layout also has the Euler angles; v1.16 and later dropped them
        self.attitude_pub.publish(VehicleAttitudeSetpoint(**px4_topics.present_fields(
            self.fields, {'timestamp': timestamp, 'q_d': list(fields.q_d),
                          'thrust_body': thrust_body, 'roll_body': fields.roll_body,
                          'pitch_body': fields.pitch_body, 'yaw_body': fields.yaw_body},
            required=('timestamp', 'q_d', 'thrust_body'))))


# mode -> its output: the setpoint it needs, its publishers and its offboard flag
OUTPUTS = {output.mode: output for output in (TorqueOutput, RatesOutput, AttitudeOutput)}


PARAMETER_SCHEMA = PX4_DDS_SCHEMA
# taken at run time: the thrust, the timeouts, the stream's rate and the torque scale; the
# mode (PX4's publishers and the controller input), PX4's names and the ids are set up
# once, so they and the others are read at start-up
SETPOINT_PARAMETERS = ('hover_thrust', 'hover_thrust_n', 'setpoint_timeout')
LIVE_PARAMETERS = (*SETPOINT_PARAMETERS, 'state_timeout', 'stream_rate_hz', 'torque_max_nm',
                   'attitude_pairing_s', 'frame_id')


class Px4DdsBridge(SetpointInputs, GatedStream, Px4Release, Px4StateInput,
                   lifecycle.ManagedNode, Node):
    """ROS 2 adapter between the controller and PX4's uXRCE-DDS topics."""

    def __init__(self, **kwargs):
        Node.__init__(self, NODE_NAME, **kwargs)
        self.settings = Settings(PX4_DDS_SCHEMA, declare_schema(
            self, PX4_DDS_SCHEMA, shipped_defaults(), live=LIVE_PARAMETERS),
            check_px4_dds_settings)
        self._runtime_parameters = RuntimeParameters(
            self, PX4_DDS_SCHEMA, self.settings, LIVE_PARAMETERS, apply=self._apply_parameters)
        self._stream_timer = None
        self.mode = self.settings['mode']
        self.managed = self.settings['managed']
        self.active = not self.managed  # unmanaged: streams from the start
        self.setpoints = px4_setpoints(self.settings)
        self.gate = StreamGate(self.settings['state_timeout'], self.settings['setpoint_timeout'])
        self.output = None  # OUTPUTS[mode], made with PX4's publishers
        self.release = None
        self.time_base = px4_encode.Px4TimeBase()
        self.samples = px4_encode.SampleLog()
        self.counts = dict.fromkeys(STATE_COUNTS + (
            'offboard_mode_sent', 'setpoints_sent', 'commands_sent', 'rejected_setpoints',
            'torque_clamped', 'thrust_clamped', 'not_sent_invalid', 'unknown_setpoint_stamp',
            'engaged_published', 'rejected_controller_status'), 0)
        self.engaged: Optional[bool] = None
        self.sent_meter = RateMeter(time.monotonic())
        self.streaming = False
        self.not_streaming_reason = 'starting'
        self.status: Optional[VehicleStatus] = None
        self._reset_state()
        self.start(self.managed, f"{self.mode} to PX4 (px4_version {self.settings['px4_version']}"
                                 f", state from {self.settings['state_source']})")

    # ----- lifecycle (managed: true; lifecycle.ManagedNode) ------------------------------

    ACTIVE_SAYS = 'streaming while state, controller and setpoints are fresh'

    def _after_activate(self) -> None:
        self._publish_engaged(bool(self.engaged))

    def _tear_down(self) -> None:
        """Destroy what configure created (PX4's endpoints too)."""
        self._stop_stream()
        self._destroy_kept()
        self._stream_timer = None
        self.release = None
        self.output = None
        self._reset_state()

    # ----- set-up -------------------------------------------------------------------------

    def _px4_publisher(self, msg_type, topic: str):
        publisher = self.make_publisher(msg_type, self.px4_name(topic), topics.px4_qos(topic))
        if self.managed and self.active:  # the release settled after activate: enable it
            publisher.on_activate(None)
        return publisher

    def _configure(self) -> None:
        """Create the ROS side now, PX4's endpoints once their names' release is known."""
        self.imu_pub = self.make_publisher(
            Imu, topics.AUTOPILOT_IMU,
            topics.qos(topics.AUTOPILOT_IMU, reliable_state=self.settings['reliable_state']))
        self.diagnostics_pub = self.make_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, topics.qos(topics.DIAGNOSTICS))
        self.engaged_pub = self.make_publisher(
            Bool, topics.AUTOPILOT_ENGAGED, topics.qos(topics.AUTOPILOT_ENGAGED))
        self._publish_engaged(False)  # until PX4 says it is armed in offboard
        output_type = OUTPUTS[self.mode]
        self._subscription(output_type.input_type, output_type.input_topic, self._on_output,
                           topics.qos(output_type.input_topic))
        self._subscribe_thrust_and_status()
        self._keep(self.destroy_service, self.create_service(
            Trigger, topics.PX4_ARM_OFFBOARD, self._on_arm_offboard))
        self._keep(self.destroy_service, self.create_service(
            Trigger, topics.PX4_DISARM, self._on_disarm))
        self._stream_timer = self._timer(1.0 / self.settings['stream_rate_hz'], self._on_stream)
        self._timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self._start_release(self._make_px4_interfaces, self._timer)

    def _apply_parameters(self, old, new, changed, _):
        """Take a run-time change: RuntimeParameters validated it."""
        self.settings = new
        if changed & set(SETPOINT_PARAMETERS):
            # the latest setpoints carry over: the stream goes on with the new thrust
            previous, self.setpoints = self.setpoints, px4_setpoints(new)
            for name in ('attitude', 'rates', 'torque', 'thrust'):
                if hasattr(previous, name) and hasattr(self.setpoints, name):
                    setattr(self.setpoints, name, getattr(previous, name))
        self.gate.state_timeout = float(new['state_timeout'])
        self.gate.status_timeout = float(new['setpoint_timeout'])
        if 'stream_rate_hz' in changed and self._stream_timer is not None:
            self._stream_timer.timer_period_ns = round(1e9 / new['stream_rate_hz'])

    def _make_px4_interfaces(self, release: str) -> None:
        """PX4's endpoints under the names of ``release``."""
        self.mode_pub = self._px4_publisher(OffboardControlMode,
                                            topics.PX4_OFFBOARD_CONTROL_MODE)
        self.command_pub = self._px4_publisher(VehicleCommand, topics.PX4_VEHICLE_COMMAND)
        self.output = OUTPUTS[self.mode](self)

        def subscribe(msg_type, topic, callback):
            self._subscription(msg_type, self.px4_name(topic), callback, topics.px4_qos(topic))
        self._make_state_inputs(subscribe)
        subscribe(VehicleStatus, topics.PX4_VEHICLE_STATUS, self._on_px4_status)

    # ----- PX4's state into ROS (msg_bridge.px4_state), its status --------------------

    def _on_px4_status(self, msg) -> None:
        self.status = msg
        engaged = self._offboard_active() and \
            msg.arming_state == VehicleStatus.ARMING_STATE_ARMED
        if engaged != self.engaged:
            self._publish_engaged(engaged)
            self.get_logger().info('PX4 follows the setpoints (armed, offboard)' if engaged
                                   else f'PX4 does not follow the setpoints (nav_state '
                                        f'{msg.nav_state}, arming_state {msg.arming_state})')

    def _publish_engaged(self, engaged: bool) -> None:
        """Tell the controller whether its output flies the vehicle (latched, on change)."""
        self.engaged = engaged
        self.counts['engaged_published'] += 1
        self.engaged_pub.publish(Bool(data=engaged))

    # ----- the controller's outputs to PX4 ------------------------------------------------

    # Two parameters: rclpy passes the message info, whose source timestamp ages a setpoint.
    def _on_output(self, msg, info) -> None:
        output = self.output
        if output is None:   # PX4's names not settled yet: nothing could go out
            return
        try:
            value = output.convert(msg)
        except ValueError as error:
            self._reject_setpoint(output.what, error)
            return
        setattr(self.setpoints, output.setpoint, self.setpoints.arrival(value, info))
        self._send_setpoint()

    def _stream_blocker(self, now: float) -> str:
        """Why nothing may go to PX4 now ('' if it may): see setpoints.StreamGate."""
        if not self.active:
            return 'inactive (lifecycle)'
        if self.release is None:
            return 'no PX4 release settled yet (px4_version auto: no PX4 topics found)'
        return self._gate_blocker(now, self.state_age(now))

    def _on_stream(self) -> None:
        now = time.monotonic()
        reason = self._stream_blocker(now)
        self.streaming = not reason
        self.not_streaming_reason = reason
        if reason:
            return
        msg = OffboardControlMode(timestamp=self.time_base.now_us(now))
        for name, value in self.output.offboard_flags.items():
            setattr(msg, name, value)
        self.mode_pub.publish(msg)
        self.counts['offboard_mode_sent'] += 1
        self.sent_meter.count('offboard_control_mode')

    def _send_setpoint(self) -> None:
        now = time.monotonic()
        if self.output is None or self.gate.reason(now, self.state_age(now), self.setpoints)[0] \
                or not self.active:
            return
        timestamp = self.time_base.now_us(now)
        try:
            thrust_body = px4_encode.thrust_body(self._thrust_command())
        except ValueError as error:  # never send a non-finite or invalid value
            self._not_sent(error)
            return
        self.output.publish(getattr(self.setpoints, self.output.setpoint).value, timestamp,
                            thrust_body)
        self.counts['setpoints_sent'] += 1
        self.sent_meter.count('setpoint')

    # ----- arming and mode, on request only -----------------------------------------------

    def _command(self, command: int, param1: float = 0.0, param2: float = 0.0) -> None:
        s = self.settings
        self.command_pub.publish(VehicleCommand(
            timestamp=self.time_base.now_us(time.monotonic()), command=int(command),
            param1=float(param1), param2=float(param2),
            target_system=s['target_system'], target_component=s['target_component'],
            source_system=s['source_system'], source_component=s['source_component'],
            from_external=True))
        self.counts['commands_sent'] += 1

    def _on_arm_offboard(self, request, response):
        if not self.streaming:
            response.success = False
            response.message = (f'not streaming ({self.not_streaming_reason}): PX4 takes '
                                'offboard only while the setpoints stream')
            return response
        self._command(VehicleCommand.VEHICLE_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                      PX4_CUSTOM_MAIN_MODE_OFFBOARD)
        self._command(VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM,
                      float(VehicleCommand.ARMING_ACTION_ARM))
        self.get_logger().info('asked PX4 for offboard and arming')
        response.success = True
        response.message = 'offboard and arm commands sent; see /diagnostics for the result'
        return response

    def _on_disarm(self, request, response):
        self._command(VehicleCommand.VEHICLE_CMD_COMPONENT_ARM_DISARM,
                      float(VehicleCommand.ARMING_ACTION_DISARM))
        response.success = True
        response.message = 'disarm command sent'
        return response

    # ----- diagnostics --------------------------------------------------------------------

    def _offboard_active(self) -> Optional[bool]:
        if self.status is None:
            return None
        return px4_topics.status_offboard_active(self.status)

    def _level_and_message(self):
        if self.release is None:
            return DiagnosticStatus.ERROR, 'no PX4 topics found (is the uXRCE-DDS agent running?)'
        if not self.time_base.synced:
            return DiagnosticStatus.ERROR, 'no PX4 state (is the uXRCE-DDS agent running?)'
        if not self.streaming:
            return DiagnosticStatus.WARN, f'not streaming: {self.not_streaming_reason}'
        if self.status is None:
            return DiagnosticStatus.WARN, 'streaming; no VehicleStatus from PX4 yet'
        armed = self.status.arming_state == VehicleStatus.ARMING_STATE_ARMED
        if not self._offboard_active() or not armed:
            return (DiagnosticStatus.WARN,
                    f'streaming; PX4 nav_state {self.status.nav_state}, '
                    f'{"armed" if armed else "disarmed"} (offboard not active)')
        return DiagnosticStatus.OK, f'streaming {self.mode} in offboard, armed'

    def _diagnostic_values(self) -> dict:
        now = time.monotonic()
        status = self.status
        return {
            'mode': self.mode,
            'px4_namespace': self.settings['px4_namespace'],
            'px4_version': self.release or 'none',
            'state_source': self.settings['state_source'],
            'state_age_s': f'{self.state_age(now):.3f}',
            'active': self.active,
            'streaming': self.streaming,
            'not_streaming_reason': self.not_streaming_reason,
            'nav_state': 'none' if status is None else int(status.nav_state),
            'arming_state': 'none' if status is None else int(status.arming_state),
            'offboard_active': self._offboard_active(),
            'engaged': self.engaged,
            'px4_time_us': self.time_base.now_us(now),
            'px4_time_resets': self.time_base.resets,
            **prefixed_rates('sent_rate_hz', self.sent_meter.take_rates(now)),
            **self.counts,
            **self.gate.diagnostic_values(),
            **self._setpoint_values(now),
        }

    def _publish_diagnostics(self) -> None:
        self._publish_report('PX4 uXRCE-DDS',
                             self.px4_name(topics.PX4_VEHICLE_STATUS) or 'PX4 not found',
                             self._level_and_message(), self._diagnostic_values())


def main(args=None) -> int:
    """Run the node until Ctrl-C; exit 2 on invalid parameters or without px4_msgs."""
    if PX4_MSGS_MISSING is not None:
        print(f'{INSTALL_PX4_MSGS} ({PX4_MSGS_MISSING})', file=sys.stderr)
        return 2
    return run_node_main(Px4DdsBridge, NODE_NAME, args, NODE_HELP)


NODE_HELP = NodeHelp(
    description=("flmpc_ros PX4 uXRCE-DDS bridge: the controller's torque (or its next-step "
                 "rates or attitude) to PX4's /fmu/in topics, PX4's attitude back as "
                 f'{topics.AUTOPILOT_IMU}; {topics.AUTOPILOT_ENGAGED} and '
                 f'{topics.DIAGNOSTICS}. No MAVLink.'),
    example='--ros-args -p mode:=body_rate -p px4_namespace:=px4_1',
    parameters=lambda: [(spec, shipped_defaults()[spec.name]) for spec in PX4_DDS_SCHEMA])

if __name__ == '__main__':
    sys.exit(main())
