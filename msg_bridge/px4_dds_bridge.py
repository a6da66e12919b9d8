"""
The ``px4_dds_bridge`` node: the controller's torque law flown on PX4 over uXRCE-DDS.

No MAVLink: PX4's own ROS 2 interface (``/fmu/in/...``, ``/fmu/out/...``, px4_msgs).
Conversions are ``msg_bridge.px4_encode`` (frames through ``flmpc_ros.ros.frames``),
topic names and QoS ``flmpc_ros.ros.topics`` (``px4_topic``, ``px4_qos``), parameters
``PX4_DDS_SCHEMA`` below (values in ``config/px4_dds_bridge.yaml``). It imports whichever
``px4_msgs`` is installed: a user's real one, or the stand-in of interfaces/.

- In from the controller: ``command/torque`` (mode thrust_and_torque), the next-step
  rates ``controller/rate_target`` (body_rate) or attitude ``controller/attitude_target``
  (attitude), and thrust from ``hover_thrust`` or ``command/thrust`` (normalized, or
  newton through ``hover_thrust`` / ``hover_thrust_n``).
- Out to PX4: OffboardControlMode at ``stream_rate_hz`` with the mode's flag, and each
  controller output as it comes (VehicleTorqueSetpoint + VehicleThrustSetpoint,
  VehicleRatesSetpoint or VehicleAttitudeSetpoint), stamped in PX4's microseconds
  (``Px4TimeBase``) with ``timestamp_sample`` of the PX4 state the output answers. When
  the controller's output is older than ``setpoint_timeout`` (the MAVLink bridge's rule,
  ``SetpointCache``) nothing goes out, so PX4's offboard-loss failsafe acts.
- Out to ROS: ``autopilot/imu`` (sensor_msgs/Imu, REP 103) from VehicleAttitude +
  VehicleAngularVelocity, one per angular-velocity sample; ``autopilot/engaged``
  (std_msgs/Bool, latched, on each change) true while PX4 is armed in offboard, so the
  controller builds nothing on an output PX4 does not apply; and ``/diagnostics`` with
  VehicleStatus's nav state, arming state and whether offboard is active.
- Services: ``px4/arm_offboard`` and ``px4/disarm`` (std_srvs/Trigger). The node never
  arms or switches mode by itself.

Garbage in (non-finite or zero-norm quaternions, non-finite vectors, PX4 samples older
than ``state_timeout`` or going back in time) is dropped and counted.
"""

import math
import sys
import time
from typing import Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.core.config import config_dir, ParamSpec, read_parameter_file, Settings
from flmpc_ros.ros import topics
from flmpc_ros.ros.messages import quaternion_xyzw, stamp_from_ns, stamp_ns, vector_xyz
from flmpc_ros.ros.node_runner import run_node
from flmpc_ros.ros.params import declare_schema
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
from msg_bridge import px4_encode
from msg_bridge.bridge import SetpointCache, Stamped
from msg_bridge.link import RateMeter
from px4_msgs.msg import OffboardControlMode, VehicleAngularVelocity, VehicleAttitude
from px4_msgs.msg import VehicleAttitudeSetpoint, VehicleCommand, VehicleRatesSetpoint
from px4_msgs.msg import VehicleStatus, VehicleThrustSetpoint, VehicleTorqueSetpoint
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float32
from std_srvs.srv import Trigger

NODE_NAME = 'px4_dds_bridge'
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6.0   # PX4's custom main mode number of offboard
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1.0
CACHE_MASK_MODES = {'body_rate': 'rates', 'attitude': 'attitude'}
NAMESPACE_CHARACTERS = set('abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_/')

PX4_DDS_SCHEMA = (
    ParamSpec('mode', 'str', '-', 'what PX4 gets: normalized torque, body rates or attitude',
              choices=px4_encode.MODES),
    ParamSpec('px4_namespace', 'str', '-',
              "PX4's PX4_UXRCE_DDS_NS: '' for /fmu/..., e.g. px4_1 for /px4_1/fmu/..."),
    ParamSpec('topic_versions', 'str', '-',
              "message-version suffixes of newer PX4 releases, 'NAME:VERSION, ...' "
              "(e.g. 'vehicle_status:1' -> /fmu/out/vehicle_status_v1); '': none"),
    ParamSpec('stream_rate_hz', 'float', 'Hz', 'OffboardControlMode rate (PX4 needs > 2)',
              10.0, 500.0),
    ParamSpec('torque_max_nm', 'float_array', 'N*m',
              "body torque (x, y, z) that PX4's normalized +-1 stands for", 0.0, 100.0,
              low_open=True, length=3),
    ParamSpec('thrust_source', 'str', '-',
              'parameter: hover_thrust; topic: command/thrust (stale: no stream)',
              choices=('parameter', 'topic')),
    ParamSpec('thrust_units', 'str', '-',
              'units of command/thrust: normalized [0, 1], or newton (x hover_thrust / '
              'hover_thrust_n)', choices=('normalized', 'newton')),
    ParamSpec('hover_thrust', 'float', '-', 'normalized thrust at hover (PX4: MPC_THR_HOVER)',
              0.0, 1.0),
    ParamSpec('hover_thrust_n', 'float', 'N', 'thrust at hover (mass x g)', 0.0, 10000.0,
              low_open=True),
    ParamSpec('setpoint_timeout', 'float', 's', 'older controller outputs stop the stream',
              0.0, 10.0, low_open=True),
    ParamSpec('state_timeout', 'float', 's', 'older PX4 samples are dropped and counted',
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
    px4_encode.parse_topic_versions(settings['topic_versions'])
    if settings['thrust_units'] == 'newton' and settings['thrust_source'] != 'topic':
        raise ValueError('thrust_units newton needs thrust_source topic')


def shipped_defaults() -> dict:
    """Return the values of config/px4_dds_bridge.yaml, the node's defaults."""
    values = read_parameter_file(config_dir() / 'px4_dds_bridge.yaml', NODE_NAME)
    return {spec.name: values[spec.name] for spec in PX4_DDS_SCHEMA}


class Px4Setpoints(SetpointCache):
    """
    The controller's latest outputs, with the MAVLink bridge's staleness rule.

    body_rate and attitude are the SetpointCache of mask mode rates and attitude;
    thrust_and_torque adds the torque, fresh by the same rule (``_fresh``).
    """

    def __init__(self, settings: Settings):
        mode = settings['mode']
        newton = settings['thrust_units'] == 'newton'
        scaling = (px4_encode.newton_scaling(settings['hover_thrust'],
                                             settings['hover_thrust_n']) if newton else 1.0)
        super().__init__({
            'mask_mode': CACHE_MASK_MODES.get(mode, 'rates'),
            'setpoint_timeout': settings['setpoint_timeout'],
            'thrust_source': settings['thrust_source'],
            'hover_thrust': settings['hover_thrust'], 'thrust_scaling': scaling})
        self.torque_mode = mode == 'thrust_and_torque'
        self.torque: Optional[Stamped] = None

    def stale_reason(self, now: float) -> str:
        """Why nothing can be sent now ('' if it can)."""
        if not self.torque_mode:
            return super().stale_reason(now)
        if not self._fresh(self.torque, now):
            return 'torque setpoint stale'
        if self.thrust_from_topic and not self._fresh(self.thrust, now):
            return 'thrust stale'
        return ''

    def age(self, now: float) -> float:
        """Age of the oldest output the stream needs (inf if one never came)."""
        if not self.torque_mode:
            return super().age(now)
        needed = [self.torque] + ([self.thrust] if self.thrust_from_topic else [])
        if any(item is None for item in needed):
            return math.inf
        return max(now - item.received for item in needed)


def _set_vector(target, values) -> None:
    target.x, target.y, target.z = (float(v) for v in values)


def _set_quaternion(target, xyzw) -> None:
    target.x, target.y, target.z, target.w = (float(v) for v in xyzw)


class Px4DdsBridge(Node):
    """ROS 2 adapter between the controller and PX4's uXRCE-DDS topics."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.settings = Settings(PX4_DDS_SCHEMA,
                                 declare_schema(self, PX4_DDS_SCHEMA, shipped_defaults()),
                                 check_px4_dds_settings)
        self.mode = self.settings['mode']
        self.setpoints = Px4Setpoints(self.settings)
        self.time_base = px4_encode.Px4TimeBase()
        self.samples = px4_encode.SampleLog()
        self.counts = dict.fromkeys((
            'offboard_mode_sent', 'setpoints_sent', 'imu_published', 'commands_sent',
            'rejected_setpoints', 'torque_clamped', 'thrust_clamped', 'not_sent_invalid',
            'rejected_attitude', 'rejected_angular_velocity', 'stale_px4_samples',
            'unpaired_rates', 'unknown_setpoint_stamp', 'engaged_published'), 0)
        self.engaged: Optional[bool] = None
        self.sent_meter = RateMeter(time.monotonic())
        self.streaming = False
        self.not_streaming_reason = 'starting'
        self.status: Optional[VehicleStatus] = None
        self._attitude = None        # (timestamp_sample, Px4 q) of the last good attitude
        self._last_rates_sample = -1
        self._last_attitude_sample = -1
        self._make_interfaces()
        self.get_logger().info(f'{self.mode} to PX4 on {self._topic(topics.PX4_VEHICLE_STATUS)}'
                               f' and the other /fmu topics')

    # ----- set-up -------------------------------------------------------------------------

    def _topic(self, topic: str) -> str:
        versions = px4_encode.parse_topic_versions(self.settings['topic_versions'])
        name = topic.rsplit('/', 1)[-1]
        return topics.px4_topic(topic, self.settings['px4_namespace'], versions.get(name, 0))

    def _px4_publisher(self, msg_type, topic: str):
        return self.create_publisher(msg_type, self._topic(topic), topics.px4_qos(topic))

    def _make_interfaces(self) -> None:
        self.mode_pub = self._px4_publisher(OffboardControlMode,
                                            topics.PX4_OFFBOARD_CONTROL_MODE)
        self.command_pub = self._px4_publisher(VehicleCommand, topics.PX4_VEHICLE_COMMAND)
        if self.mode == 'thrust_and_torque':
            self.torque_pub = self._px4_publisher(VehicleTorqueSetpoint,
                                                  topics.PX4_TORQUE_SETPOINT)
            self.thrust_pub = self._px4_publisher(VehicleThrustSetpoint,
                                                  topics.PX4_THRUST_SETPOINT)
            self.create_subscription(WrenchStamped, topics.TORQUE_COMMAND, self._on_torque,
                                     topics.qos(topics.TORQUE_COMMAND))
        elif self.mode == 'body_rate':
            self.rates_pub = self._px4_publisher(VehicleRatesSetpoint, topics.PX4_RATES_SETPOINT)
            self.create_subscription(Vector3Stamped, topics.RATE_TARGET, self._on_rate_target,
                                     topics.qos(topics.RATE_TARGET))
        else:
            self.attitude_pub = self._px4_publisher(VehicleAttitudeSetpoint,
                                                    topics.PX4_ATTITUDE_SETPOINT)
            self.create_subscription(QuaternionStamped, topics.ATTITUDE_TARGET,
                                     self._on_attitude_target, topics.qos(topics.ATTITUDE_TARGET))
        if self.settings['thrust_source'] == 'topic':
            self.create_subscription(Float32, topics.THRUST_COMMAND, self._on_thrust,
                                     topics.qos(topics.THRUST_COMMAND))
        self.imu_pub = self.create_publisher(
            Imu, topics.AUTOPILOT_IMU,
            topics.qos(topics.AUTOPILOT_IMU, reliable_state=self.settings['reliable_state']))
        self.diagnostics_pub = self.create_publisher(
            DiagnosticArray, topics.DIAGNOSTICS, topics.qos(topics.DIAGNOSTICS))
        self.engaged_pub = self.create_publisher(
            Bool, topics.AUTOPILOT_ENGAGED, topics.qos(topics.AUTOPILOT_ENGAGED))
        self._publish_engaged(False)  # until PX4 says it is armed in offboard
        for msg_type, topic, callback in (
                (VehicleAttitude, topics.PX4_VEHICLE_ATTITUDE, self._on_px4_attitude),
                (VehicleAngularVelocity, topics.PX4_ANGULAR_VELOCITY, self._on_px4_rates),
                (VehicleStatus, topics.PX4_VEHICLE_STATUS, self._on_px4_status)):
            self.create_subscription(msg_type, self._topic(topic), callback,
                                     topics.px4_qos(topic))
        self.create_service(Trigger, topics.PX4_ARM_OFFBOARD, self._on_arm_offboard)
        self.create_service(Trigger, topics.PX4_DISARM, self._on_disarm)
        self.create_timer(1.0 / self.settings['stream_rate_hz'], self._on_stream)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)

    # ----- PX4's state into ROS -----------------------------------------------------------

    def _px4_sample_ok(self, timestamp: int, sample: int, last_sample: int, what: str) -> bool:
        """Sync the time base; drop (and count) a sample that is stale or goes back."""
        now = time.monotonic()
        resets = self.time_base.resets
        self.time_base.observe(timestamp, now)
        if self.time_base.resets != resets:  # PX4 restarted: its samples start again
            self._last_attitude_sample = self._last_rates_sample = last_sample = -1
        if sample <= last_sample or \
                self.time_base.age_s(sample, now) > self.settings['state_timeout']:
            self.counts['stale_px4_samples'] += 1
            self.get_logger().warning(f'dropped a stale {what} sample',
                                      throttle_duration_sec=WARN_THROTTLE_S)
            return False
        return True

    def _on_px4_attitude(self, msg: VehicleAttitude) -> None:
        try:
            orientation = px4_encode.ros_state(msg.q, (0.0, 0.0, 0.0)).orientation_xyzw
        except ValueError as error:
            self._reject_px4('rejected_attitude', 'VehicleAttitude', error)
            return
        sample = int(msg.timestamp_sample) or int(msg.timestamp)
        if self._px4_sample_ok(int(msg.timestamp), sample, self._last_attitude_sample,
                               'attitude'):
            self._last_attitude_sample = sample
            self._attitude = (sample, orientation)

    def _on_px4_rates(self, msg: VehicleAngularVelocity) -> None:
        sample = int(msg.timestamp_sample) or int(msg.timestamp)
        if self._attitude is None:
            return
        try:
            rates = px4_encode.ros_rates(msg.xyz)
        except ValueError as error:
            self._reject_px4('rejected_angular_velocity', 'VehicleAngularVelocity', error)
            return
        if not self._px4_sample_ok(int(msg.timestamp), sample, self._last_rates_sample,
                                   'angular velocity'):
            return
        self._last_rates_sample = sample
        if not px4_encode.pair_fresh(sample, self._attitude[0],
                                     self.settings['attitude_pairing_s']):
            self.counts['unpaired_rates'] += 1
            return
        self._publish_imu(px4_encode.Px4State(self._attitude[1], rates), sample)

    def _reject_px4(self, key: str, what: str, error: ValueError) -> None:
        self.counts[key] += 1
        self.get_logger().warning(f'rejected {what}: {error}',
                                  throttle_duration_sec=WARN_THROTTLE_S)

    def _publish_imu(self, state: px4_encode.Px4State, sample_us: int) -> None:
        # stamp: when PX4 took the sample, in this node's clock (its age subtracted)
        now = self.get_clock().now().nanoseconds
        age_ns = max(0.0, self.time_base.age_s(sample_us, time.monotonic())) * 1e9
        stamp = max(1, int(now - age_ns))
        msg = Imu()
        msg.header.stamp = stamp_from_ns(stamp)
        msg.header.frame_id = self.settings['frame_id']
        _set_quaternion(msg.orientation, state.orientation_xyzw)
        _set_vector(msg.angular_velocity, state.angular_velocity_flu)
        msg.linear_acceleration_covariance[0] = -1.0  # REP 145: no estimate
        self.samples.add(stamp, sample_us)
        self.imu_pub.publish(msg)
        self.counts['imu_published'] += 1

    def _on_px4_status(self, msg: VehicleStatus) -> None:
        self.status = msg
        engaged = bool(self._offboard_active()) and \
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

    def _reject_setpoint(self, what: str, error: ValueError) -> None:
        self.counts['rejected_setpoints'] += 1
        self.get_logger().warning(f'rejected {what}: {error}',
                                  throttle_duration_sec=WARN_THROTTLE_S)

    # Two parameters: rclpy passes the message info, whose source timestamp ages a setpoint.
    def _on_torque(self, msg: WrenchStamped, info) -> None:
        try:
            torque = px4_encode.normalized_torque(vector_xyz(msg.wrench.torque),
                                                  self.settings['torque_max_nm'])
        except ValueError as error:
            self._reject_setpoint('torque', error)
            return
        self.setpoints.torque = self.setpoints.arrival((torque, stamp_ns(msg.header.stamp)), info)
        self._send_setpoint()

    def _on_rate_target(self, msg: Vector3Stamped, info) -> None:
        try:
            rates = px4_encode.rates_setpoint_fields(vector_xyz(msg.vector))
        except ValueError as error:
            self._reject_setpoint('rate setpoint', error)
            return
        self.setpoints.rates = self.setpoints.arrival(rates, info)
        self._send_setpoint()

    def _on_attitude_target(self, msg: QuaternionStamped, info) -> None:
        try:
            fields = px4_encode.attitude_setpoint_fields(quaternion_xyzw(msg.quaternion))
        except ValueError as error:
            self._reject_setpoint('attitude setpoint', error)
            return
        self.setpoints.attitude = self.setpoints.arrival(fields, info)
        self._send_setpoint()

    def _on_thrust(self, msg: Float32, info) -> None:
        if not math.isfinite(msg.data):
            self._reject_setpoint('thrust', ValueError(f'thrust {msg.data!r} is not finite'))
            return
        self.setpoints.thrust = self.setpoints.arrival(float(msg.data), info)

    def _stream_blocker(self, now: float) -> str:
        if not self.time_base.synced:
            return 'no PX4 state yet'
        return self.setpoints.stale_reason(now)

    def _on_stream(self) -> None:
        now = time.monotonic()
        reason = self._stream_blocker(now)
        self.streaming = not reason
        self.not_streaming_reason = reason
        if reason:
            return
        msg = OffboardControlMode(timestamp=self.time_base.now_us(now))
        for name, value in px4_encode.offboard_flags(self.mode).items():
            setattr(msg, name, value)
        self.mode_pub.publish(msg)
        self.counts['offboard_mode_sent'] += 1
        self.sent_meter.count('offboard_control_mode')

    def _thrust(self) -> Optional[float]:
        thrust, clamped = self.setpoints.thrust_command()
        if clamped:
            self.counts['thrust_clamped'] += 1
            self.get_logger().warning(f'thrust clamped to {thrust:g} (range [0, 1])',
                                      throttle_duration_sec=WARN_THROTTLE_S)
        return thrust

    def _send_setpoint(self) -> None:
        now = time.monotonic()
        if self._stream_blocker(now):
            return
        timestamp = self.time_base.now_us(now)
        try:
            thrust_body = px4_encode.thrust_body(self._thrust())
        except ValueError as error:  # never send a non-finite or invalid value
            self.counts['not_sent_invalid'] += 1
            self.get_logger().error(f'setpoint not sent: {error}',
                                    throttle_duration_sec=WARN_THROTTLE_S)
            return
        if self.mode == 'thrust_and_torque':
            (xyz, clamped), answered_ns = self.setpoints.torque.value
            sample = self.samples.sample_for(answered_ns)
            if sample is None:
                self.counts['unknown_setpoint_stamp'] += 1
                sample = timestamp
            if clamped:
                self.counts['torque_clamped'] += 1
            self.torque_pub.publish(VehicleTorqueSetpoint(
                timestamp=timestamp, timestamp_sample=sample, xyz=xyz))
            self.thrust_pub.publish(VehicleThrustSetpoint(
                timestamp=timestamp, timestamp_sample=sample, xyz=thrust_body))
        elif self.mode == 'body_rate':
            roll, pitch, yaw = self.setpoints.rates.value
            self.rates_pub.publish(VehicleRatesSetpoint(
                timestamp=timestamp, roll=roll, pitch=pitch, yaw=yaw, thrust_body=thrust_body))
        else:
            fields = self.setpoints.attitude.value
            self.attitude_pub.publish(VehicleAttitudeSetpoint(
                timestamp=timestamp, roll_body=fields.roll_body, pitch_body=fields.pitch_body,
                yaw_body=fields.yaw_body, q_d=list(fields.q_d), thrust_body=thrust_body))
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
        status = self.status
        if status is None:
            return None
        accepts = getattr(status, 'accepts_offboard_setpoints', None)  # newer PX4 only
        in_offboard = status.nav_state == VehicleStatus.NAVIGATION_STATE_OFFBOARD
        return bool(accepts) if accepts is not None else in_offboard

    def _level_and_message(self):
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
            'streaming': self.streaming,
            'not_streaming_reason': self.not_streaming_reason,
            'setpoint_age_s': f'{self.setpoints.age(now):.3f}',
            'nav_state': 'none' if status is None else int(status.nav_state),
            'arming_state': 'none' if status is None else int(status.arming_state),
            'offboard_active': self._offboard_active(),
            'engaged': self.engaged,
            'px4_time_us': self.time_base.now_us(now),
            'px4_time_resets': self.time_base.resets,
            **{f'sent_rate_hz.{name}': f'{rate:.1f}'
               for name, rate in self.sent_meter.take_rates(now).items()},
            **self.counts,
            'setpoints_stale_on_arrival': self.setpoints.stale_on_arrival,
            **self.setpoints.hop_summary(),
        }

    def _publish_diagnostics(self) -> None:
        level, message = self._level_and_message()
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: PX4 uXRCE-DDS',
                                  message=message,
                                  hardware_id=self._topic(topics.PX4_VEHICLE_STATUS))
        status.values = [KeyValue(key=key, value=str(value))
                         for key, value in self._diagnostic_values().items()]
        report = DiagnosticArray(status=[status])
        report.header.stamp = self.get_clock().now().to_msg()
        self.diagnostics_pub.publish(report)


def main(args=None) -> int:
    """Run the node until Ctrl-C; exit 2 on invalid parameters."""
    return run_node(Px4DdsBridge, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
