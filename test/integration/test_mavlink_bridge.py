"""
Integration tests of the mavlink_bridge node against a pymavlink autopilot peer.

Everything runs on this machine: the bridge (and, end to end, the controller) as
separate processes on their own ROS_DOMAIN_ID (160-179) with LOCALHOST discovery,
and MAVLink over real UDP and TCP sockets on 127.0.0.1 (ports from the OS). No
PX4 or ArduPilot SITL can run here; ``mavlink_peer.MavlinkPeer`` plays the autopilot.
"""

import math
import socket
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.ros import controller_status, frames, topics
from flmpc_ros.ros.controller_status import ControllerStatus
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc
import pytest
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool, Float32
from support.autopilot_peer import AutopilotPeer
from support.mavlink_peer import MavlinkPeer, signing_timestamp
from support.ros_helpers import read_log, ros_processes_fixture, RosClient  # noqa: F401

pytestmark = pytest.mark.integration

LOCALHOST = '127.0.0.1'
RATE_HZ = 50.0
SETPOINT_TIMEOUT_S = 0.1
START_TIMEOUT_S = 20.0
FAST_LINK = {'heartbeat_timeout': 1.5, 'reconnect_min': 0.2, 'reconnect_max': 1.0,
             'setpoint_timeout': SETPOINT_TIMEOUT_S, 'rate_hz': RATE_HZ}
ROS_FACING_EAST = (0.0, 0.0, 0.0, 1.0)  # ROS yaw 0 -> NED yaw +90 deg
SQRT_HALF = math.sqrt(0.5)
KEY = bytes(range(100, 132))


def free_port(kind=socket.SOCK_DGRAM) -> int:
    """Return a port on 127.0.0.1 that was free a moment ago (bound to port 0)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOCALHOST, 0))
        return probe.getsockname()[1]


def ned_q(roll, pitch, yaw):
    """Return the MAVLink (w, x, y, z) of a Z-Y-X Euler attitude in NED/FRD."""
    x, y, z, w = Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_quat()
    return (w, x, y, z)


def same_rotation(q1, q2, atol=1e-4) -> bool:
    q1, q2 = np.asarray(q1, float), np.asarray(q2, float)
    return bool(np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol))


def orientation(msg: Imu):
    q = msg.orientation
    return (q.x, q.y, q.z, q.w)


def shows_pose(imu_messages, q_wxyz, since=-math.inf) -> bool:
    """Whether an Imu received after ``since`` carries the NED attitude ``q_wxyz``."""
    expected = frames.mavlink_quaternion_to_ros(q_wxyz)
    return any(same_rotation(orientation(m), expected) for t, m in imu_messages if t >= since)


def start_bridge(ros_processes, domain, connection, **params):
    values = {'connection': connection, **FAST_LINK, **params}
    return ros_processes('mavlink_bridge', domain, params=values)


def bridge_diagnostics(ros: RosClient) -> list:
    """Collect the bridge's diagnostic values: a list of dicts, one per report."""
    reports = []

    def keep(msg):
        for status in msg.status:
            if status.name.startswith('mavlink_bridge'):
                reports.append({kv.key: kv.value for kv in status.values}
                               | {'_level': status.level, '_message': status.message})

    ros.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, keep,
                                 topics.qos(topics.DIAGNOSTICS))
    return reports


class SetpointSource:
    """
    Publishes the controller's next-step setpoint topics at 100 Hz, as it would.

    And its ``controller/status`` (controlling on a fresh state) all along: without it
    the bridge streams nothing (its stream rule).
    """

    def __init__(self, ros: RosClient, q_ros_xyzw=ROS_FACING_EAST, rates_flu=(0.0, 0.0, 0.0)):
        self.q, self.rates = q_ros_xyzw, rates_flu
        self.enabled = True
        self.last_published = None
        self.attitude_pub = ros.publisher(topics.ATTITUDE_TARGET, QuaternionStamped,
                                          topics.qos(topics.ATTITUDE_TARGET))
        self.rate_pub = ros.publisher(topics.RATE_TARGET, Vector3Stamped,
                                      topics.qos(topics.RATE_TARGET))
        ros.node.create_timer(0.01, self._publish)
        self.status_pub = ros.publisher(topics.CONTROLLER_STATUS, DiagnosticStatus,
                                        topics.qos(topics.CONTROLLER_STATUS))
        ros.node.create_timer(topics.CONTROLLER_STATUS_PERIOD_S, self._publish_status)

    def _publish_status(self):
        self.status_pub.publish(controller_status.to_message(
            ControllerStatus(True, False, 0.005, None, False), DiagnosticStatus, KeyValue))

    def _publish(self):
        if not self.enabled:
            return
        attitude = QuaternionStamped()
        attitude.quaternion.x, attitude.quaternion.y, attitude.quaternion.z, \
            attitude.quaternion.w = self.q
        rates = Vector3Stamped()
        rates.vector.x, rates.vector.y, rates.vector.z = self.rates
        self.attitude_pub.publish(attitude)
        self.rate_pub.publish(rates)
        self.last_published = time.monotonic()


def wait_streaming(ros, peer, proc, count=5):
    ok = ros.spin_until(lambda: len(peer.messages('SET_ATTITUDE_TARGET')) >= count,
                        START_TIMEOUT_S)
    assert ok, f'no SET_ATTITUDE_TARGET stream; bridge log:\n{read_log(proc)}'


def crc_is_valid(msg) -> bool:
    """Recompute the X.25 CRC (with CRC_EXTRA) of a received frame."""
    buf = bytes(msg.get_msgbuf())
    signed = buf[2] & mavlink.MAVLINK_IFLAG_SIGNED
    body = buf[:-13] if signed else buf
    crc = x25crc(body[1:-2])
    crc.accumulate(bytes([type(msg).crc_extra]))
    return int.from_bytes(body[-2:], 'little') == crc.crc


def rate_over(arrivals, start, end) -> float:
    window = [t for t in arrivals if start <= t < end]
    return (len(window) - 1) / (window[-1] - window[0])


# ----- UDP with PX4: fields, rate, heartbeat, stream requests, echo -----------------------

def test_udp_px4_fields_rate_heartbeat_requests_and_echo(ros_processes):
    port = free_port()
    with MavlinkPeer('udp', port=port, autopilot='px4', echo_rate_hz=10.0) as peer, \
            RosClient(160) as ros:
        # attitude_rates, not PX4's default rates: the quaternion's frame change is checked too
        proc = start_bridge(ros_processes, 160, f'udpin:{LOCALHOST}:{port}',
                            mask_mode='attitude_rates')
        echoes = ros.collect(topics.AUTOPILOT_TARGET_ECHO, QuaternionStamped,
                             topics.qos(topics.AUTOPILOT_TARGET_ECHO))
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros, ROS_FACING_EAST)
        wait_streaming(ros, peer, proc)
        start = time.monotonic()
        ros.spin_for(3.0)
        end = time.monotonic()

        # it streams; how close to rate_hz is an flmpc-bench soak budget (bench/budgets.py)
        assert len([t for t in peer.arrivals('SET_ATTITUDE_TARGET') if start <= t < end]) >= 2

        command = peer.messages('SET_ATTITUDE_TARGET')[-1]
        assert crc_is_valid(command)
        assert (command.get_srcSystem(), command.get_srcComponent()) == (1, 191)
        assert (command.target_system, command.target_component) == (1, 1)
        assert command.type_mask == 0  # attitude_rates: nothing ignored, never 64
        assert np.allclose(command.q, (SQRT_HALF, 0.0, 0.0, SQRT_HALF), atol=1e-6)
        assert command.thrust == pytest.approx(0.5)

        beats = peer.messages('HEARTBEAT', since=start)
        assert all(b.type == 18 and b.autopilot == 8 for b in beats)
        assert 2 <= len(beats) <= 5  # 1 Hz over 3 s
        requested = {int(c.param1): c.param2 for c in peer.messages('COMMAND_LONG')
                     if c.command == 511}
        assert {31, 30, 105, 83} <= set(requested)
        assert requested[31] == pytest.approx(1e4)  # 100 Hz
        assert peer.rates_hz['ATTITUDE_QUATERNION'] == pytest.approx(100.0)

        assert echoes, 'no ATTITUDE_TARGET echo on autopilot/attitude_target'
        assert same_rotation(_xyzw(echoes[-1].quaternion), ROS_FACING_EAST, atol=1e-6)
        assert ros.spin_until(lambda: any(d.get('streaming') == 'True' for d in diagnostics),
                              3.0)
        last = diagnostics[-1]
        assert int(last['sent']) > 100 and last['target'] == '1/1'
        assert last['stream_request.ATTITUDE_QUATERNION'] == 'accepted'
        assert float(last['heartbeat_age_s']) < 1.5
        assert last['_message'] == 'streaming in OFFBOARD, armed'


# ----- the link's diagnostics: mode, armed, setpoint age, echo round trip ----------------

ECHO_LATENCY_S = 0.025   # the peer's one-way latency, each direction
ECHO_RATE_HZ = 50.0      # ATTITUDE_TARGET requested at this rate


@pytest.mark.serial  # its timing bound assumes no other worker on the cores
def test_link_diagnostics_report_mode_armed_setpoint_age_and_echo_round_trip(ros_processes):
    """
    The bridge's /diagnostics against an autopilot with 25 ms of latency each way.

    PX4 grants OFFBOARD after 1 s of stream: before that the report says the mode does not
    accept the stream, after it says it does. A yaw setpoint that changes every 10 ms lets
    each ATTITUDE_TARGET echo be matched to the message it answers: the echo round trip is
    the two latencies plus the wait for the next echo (up to 1/50 s) and the bridge's
    polling, and never less than the TIMESYNC round trip of the same link. The setpoint's
    age when sent is under the stream's period plus the source's. The RC pilot's disarm
    and switch to Position mode show in the next report, as a warning.
    """
    port = free_port()
    with AutopilotPeer('px4', 'udp', port=port, rate_loop='ideal', latency_s=ECHO_LATENCY_S,
                       jitter_s=0.0) as peer, RosClient(173) as ros:
        # the attitude is sent (not PX4's default rates), so that each echo can be matched
        proc = start_bridge(ros_processes, 173, f'udpin:{LOCALHOST}:{port}',
                            target_echo_rate_hz=ECHO_RATE_HZ, timesync_rate_hz=10.0,
                            mask_mode='attitude_rates')
        diagnostics = bridge_diagnostics(ros)
        engaged = ros.collect(topics.AUTOPILOT_ENGAGED, Bool,
                              topics.qos(topics.AUTOPILOT_ENGAGED))
        source = SetpointSource(ros)
        yaw = [0.0]

        def turn():  # a new attitude every 10 ms, so that every echo can be told apart
            yaw[0] += 1e-3
            source.q = (0.0, 0.0, math.sin(yaw[0] / 2.0), math.cos(yaw[0] / 2.0))

        ros.node.create_timer(0.01, turn)
        wait_streaming(ros, peer, proc)
        assert ros.spin_until(lambda: any(d.get('flight_mode') == 'POSCTL' for d in diagnostics),
                              5.0), f'no report before OFFBOARD; log:\n{read_log(proc)}'
        refused = next(d for d in diagnostics if d.get('flight_mode') == 'POSCTL')
        assert refused['accepting_mode'] == 'False' and refused['accepting_modes'] == 'OFFBOARD'
        assert refused['_level'] == DiagnosticStatus.WARN
        assert [m.data for m in engaged] == [False]  # streaming, but PX4 does not fly it

        def settled(d):
            return d.get('accepting_mode') == 'True' and d.get('echo_round_trip_s') != 'none' \
                and d.get('link_round_trip_s') != 'none' and int(d['echo_matched']) >= 50
        assert ros.spin_until(lambda: any(settled(d) for d in diagnostics), 10.0), \
            f'no settled report: {diagnostics[-1:]}; log:\n{read_log(proc)}'
        first = next(d for d in diagnostics if settled(d))

        def matched_since_first(d):
            return int(d['echo_matched']) - int(first['echo_matched'])
        # reports come once a second: wait for one that has 50 more echoes matched (about
        # 1 s at 50 Hz), not a fixed time, which may hold one report or two
        assert ros.spin_until(lambda: matched_since_first(diagnostics[-1]) >= 50, 5.0), \
            f'fewer than 50 echoes matched in 5 s: {diagnostics[-1]}'
        last = diagnostics[-1]
        assert settled(last) and last['_level'] == DiagnosticStatus.OK
        assert last['_message'] == 'streaming in OFFBOARD, armed' and last['armed'] == 'True'
        echo_rtt, timesync_rtt = float(last['echo_round_trip_s']), float(last['link_round_trip_s'])
        assert 2 * ECHO_LATENCY_S <= timesync_rtt < 2 * ECHO_LATENCY_S + 0.03
        assert timesync_rtt - 0.005 <= echo_rtt <= timesync_rtt + 1.0 / ECHO_RATE_HZ + 0.03
        assert 2 * ECHO_LATENCY_S <= float(last['echo_round_trip_max_s']) < 0.3
        # in OFFBOARD the echo is the setpoint the peer flies: few fail to match a sent one
        # (before it, in POSCTL, the peer echoes its own level-hold target: unmatched)
        matched, unmatched = (int(last[k]) - int(first[k])
                              for k in ('echo_matched', 'echo_unmatched'))
        assert matched >= 50 and unmatched <= 0.1 * matched
        age, age_max = (float(last[k]) for k in ('setpoint_age_at_send_s',
                                                 'setpoint_age_at_send_max_s'))
        assert 0.0 <= age <= age_max <= SETPOINT_TIMEOUT_S  # older ones are never sent

        peer.pilot(armed=False)
        assert ros.spin_until(lambda: diagnostics[-1].get('armed') == 'False', 3.0)
        disarmed = diagnostics[-1]
        assert disarmed['_level'] == DiagnosticStatus.WARN and 'disarmed' in disarmed['_message']
        peer.pilot(mode='POSCTL', armed=True)
        assert ros.spin_until(lambda: diagnostics[-1].get('flight_mode') == 'POSCTL', 3.0)
        report = diagnostics[-1]
        assert report['accepting_mode'] == 'False' and report['armed'] == 'True'
        assert report['_level'] == DiagnosticStatus.WARN
        assert 'mode POSCTL, not OFFBOARD' in report['_message']
        # autopilot/engaged followed it: OFFBOARD and armed, then disarmed (and POSCTL)
        assert [m.data for m in engaged] == [False, True, False], [m.data for m in engaged]
        peer.pilot(mode='OFFBOARD', armed=True)
        assert ros.spin_until(lambda: len(engaged) == 4, 3.0), [m.data for m in engaged]
        assert engaged[-1].data is True


def _xyzw(q):
    return (q.x, q.y, q.z, q.w)


# ----- read-back in REP 103 -----------------------------------------------------------------

def test_read_back_on_imu_in_rep103(ros_processes):
    port = free_port()
    pose = (0.2, -0.1, 0.5)  # NED/FRD roll, pitch, yaw
    rates_frd = (0.1, 0.2, 0.3)
    with MavlinkPeer('udp', port=port, autopilot='px4') as peer, RosClient(161) as ros:
        peer.set_attitude(ned_q(0.0, 0.0, 0.0))  # level, facing north
        proc = start_bridge(ros_processes, 161, f'udpin:{LOCALHOST}:{port}')
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        assert ros.spin_until(lambda: len(imu) > 5, START_TIMEOUT_S), read_log(proc)
        yaw, pitch, roll = Rotation.from_quat(orientation(imu[-1][1])).as_euler('ZYX')
        assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-5)
        assert imu[-1][1].header.frame_id == 'base_link'

        changed = time.monotonic()
        peer.set_attitude(ned_q(*pose), rates_frd)
        assert ros.spin_until(lambda: shows_pose(imu, ned_q(*pose), changed), 3.0)
        ros.spin_for(1.0)
        msg = imu[-1][1]
        expected_rpy = frames.core_euler_to_ros_rpy(pose)
        yaw, pitch, roll = Rotation.from_quat(orientation(msg)).as_euler('ZYX')
        assert (roll, pitch, yaw) == pytest.approx(tuple(expected_rpy), abs=1e-5)
        assert (roll, pitch) == pytest.approx((0.2, 0.1), abs=1e-5)  # FLU: pitch sign flips
        assert yaw == pytest.approx(math.pi / 2 - 0.5, abs=1e-5)    # ENU yaw from east
        w = msg.angular_velocity
        assert (w.x, w.y, w.z) == pytest.approx((0.1, -0.2, -0.3), abs=1e-6)
        assert msg.linear_acceleration_covariance[0] == -1.0  # the peer sends no HIGHRES_IMU
        rate = rate_over([t for t, _ in imu], changed, time.monotonic())
        assert rate > 50.0  # the requested 100 Hz stream, not the peer's initial 20 Hz


# ----- stale setpoint -----------------------------------------------------------------------

def test_stale_setpoint_stops_stream_within_two_periods_and_resumes(ros_processes):
    port = free_port()
    with MavlinkPeer('udp', port=port) as peer, RosClient(162) as ros:
        # both fields sent (not PX4's default rates): a broken attitude must stop it too
        proc = start_bridge(ros_processes, 162, f'udpin:{LOCALHOST}:{port}',
                            mask_mode='attitude_rates')
        source = SetpointSource(ros)
        wait_streaming(ros, peer, proc, count=20)
        source.enabled = False
        ros.spin_for(0.02)
        stopped = source.last_published
        ros.spin_for(1.0)
        after = peer.arrivals('SET_ATTITUDE_TARGET', since=stopped)
        # the setpoint turns stale SETPOINT_TIMEOUT_S after it arrived; the stream must
        # end within two periods of that (plus 30 ms for delivery and scheduling)
        limit = SETPOINT_TIMEOUT_S + 2.0 / RATE_HZ + 0.03
        assert after and after[-1] - stopped <= limit, f'{after[-1] - stopped:.3f} s'
        assert not peer.arrivals('SET_ATTITUDE_TARGET', since=stopped + limit)
        resumed = time.monotonic()
        source.enabled = True
        assert ros.spin_until(
            lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=resumed)) >= 10, 2.0)
        first = peer.arrivals('SET_ATTITUDE_TARGET', since=resumed)[0]
        assert first - resumed < 0.2

        diagnostics = bridge_diagnostics(ros)
        source.q = (math.nan, 0.0, 0.0, 1.0)  # a broken controller output counts as none
        poisoned = time.monotonic()
        ros.spin_for(1.0)
        assert not peer.arrivals('SET_ATTITUDE_TARGET', since=poisoned + limit)
        assert all(np.all(np.isfinite(c.q)) for c in peer.messages('SET_ATTITUDE_TARGET'))
        assert ros.spin_until(
            lambda: diagnostics and int(diagnostics[-1]['rejected_setpoints']) > 50, 3.0)


# ----- garbage input ------------------------------------------------------------------------

def _garbage(peer: MavlinkPeer, bad_pose, rng):
    """Random bytes, truncated frames and bad-CRC frames (which carry ``bad_pose``)."""
    encoder = peer.encoder(peer.system, peer.component)
    for _ in range(20):
        peer.send_raw(rng.integers(0, 256, size=int(rng.integers(1, 300)),
                                   dtype=np.uint8).tobytes())
        frame = bytearray(peer.attitude_quaternion(bad_pose).pack(encoder))
        peer.send_raw(bytes(frame[:int(rng.integers(1, len(frame) - 1))]))  # truncated
        frame[-1] ^= 0x5A  # bad CRC
        peer.send_raw(bytes(frame))
        peer.send_raw(b'\xfd\xff' + bytes(20))  # a header claiming 255 bytes
        time.sleep(0.005)


@pytest.mark.parametrize('transport, domain', [('udp', 163), ('tcp', 164)])
def test_garbage_input_no_crash_and_later_frames_processed(ros_processes, transport, domain):
    rng = np.random.default_rng(domain)
    port = free_port() if transport == 'udp' else 0
    with MavlinkPeer(transport, port=port) as peer, RosClient(domain) as ros:
        connection = (f'udpin:{LOCALHOST}:{peer.port}' if transport == 'udp'
                      else f'tcp:{LOCALHOST}:{peer.port}')
        proc = start_bridge(ros_processes, domain, connection, heartbeat_timeout=5.0)
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros)
        wait_streaming(ros, peer, proc)
        bad_pose, good_pose = ned_q(0.7, 0.0, 0.0), ned_q(-0.3, 0.2, 1.0)
        _garbage(peer, bad_pose, rng)
        after = time.monotonic()
        peer.set_attitude(good_pose)
        assert ros.spin_until(lambda: shows_pose(imu, good_pose, after), 5.0), read_log(proc)
        assert ros.spin_until(
            lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=after)) > 20, 3.0)
        assert proc.poll() is None, read_log(proc)
        assert not shows_pose(imu, bad_pose), 'a corrupted frame reached autopilot/imu'
        assert ros.spin_until(lambda: diagnostics and int(diagnostics[-1]['parse_errors']) > 0,
                              3.0)
        assert int(diagnostics[-1]['link_losses']) == 0


# ----- addressing ---------------------------------------------------------------------------

def test_other_systems_ignored_and_target_adopted_from_autopilot_heartbeat(ros_processes):
    port = free_port()
    with MavlinkPeer('udp', port=port) as peer, RosClient(165) as ros:
        peer.pause('HEARTBEAT')
        gcs, companion = peer.encoder(255, 190), peer.encoder(7, 191)
        stranger, gimbal = peer.encoder(42, 1), peer.encoder(1, 154)
        stray_pose = ned_q(0.0, 0.6, 0.0)

        def not_the_autopilot():
            peer.send(peer.heartbeat(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, gcs),
                      gcs)
            peer.send(peer.heartbeat(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                     mavlink.MAV_AUTOPILOT_INVALID, companion), companion)
            peer.send(peer.attitude_quaternion(stray_pose, mav=gcs), gcs)

        peer.every(0.1, not_the_autopilot)
        proc = start_bridge(ros_processes, 165, f'udpin:{LOCALHOST}:{port}')
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros)
        assert ros.spin_until(lambda: len(diagnostics) >= 2, START_TIMEOUT_S), read_log(proc)
        assert not peer.messages('SET_ATTITUDE_TARGET') and not peer.messages('HEARTBEAT')
        assert not imu and diagnostics[-1]['target'] == ''

        peer.pause('HEARTBEAT', False)  # now the autopilot speaks

        def other_vehicle_and_component():
            peer.send(peer.heartbeat(mav=stranger), stranger)
            peer.send(peer.attitude_quaternion(stray_pose, mav=stranger), stranger)
            peer.send(peer.attitude_quaternion(stray_pose, mav=gimbal), gimbal)

        peer.every(0.02, other_vehicle_and_component)
        wait_streaming(ros, peer, proc, count=50)
        commands = peer.messages('SET_ATTITUDE_TARGET')
        assert {(c.target_system, c.target_component) for c in commands} == {(1, 1)}
        assert {(c.get_srcSystem(), c.get_srcComponent()) for c in commands} == {(1, 191)}
        assert imu and not shows_pose(imu, stray_pose), 'another system reached autopilot/imu'
        assert ros.spin_until(lambda: int(diagnostics[-1]['ignored_other_system']) > 20
                              and int(diagnostics[-1]['ignored_other_component']) > 20, 3.0)
        assert diagnostics[-1]['target'] == '1/1'


def test_ids_and_thrust_from_parameters_and_topic(ros_processes):
    with MavlinkPeer('tcp') as peer, RosClient(166) as ros:
        other = peer.encoder(42, 1)
        other_pose = ned_q(0.0, 0.0, -1.0)
        peer.every(0.02, lambda: peer.send(peer.attitude_quaternion(other_pose, mav=other),
                                           other))
        peer.every(0.5, lambda: peer.send(peer.heartbeat(mav=other), other))
        proc = start_bridge(ros_processes, 166, f'tcp:{LOCALHOST}:{peer.port}',
                            target_system=42, target_component=1, source_system=200,
                            thrust_source='topic', thrust_scaling=2.0)
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        SetpointSource(ros)
        thrust = ros.publisher(topics.THRUST_COMMAND, Float32, topics.qos(topics.THRUST_COMMAND))
        ros.spin_for(2.0)
        assert not peer.messages('SET_ATTITUDE_TARGET'), 'streamed without a thrust command'
        thrust_value = [0.3]
        ros.node.create_timer(0.01, lambda: thrust.publish(Float32(data=thrust_value[0])))
        wait_streaming(ros, peer, proc)
        command = peer.messages('SET_ATTITUDE_TARGET')[-1]
        assert (command.target_system, command.target_component) == (42, 1)
        assert (command.get_srcSystem(), command.get_srcComponent()) == (200, 191)
        assert command.thrust == pytest.approx(0.6)  # 0.3 x thrust_scaling 2
        thrust_value[0] = 0.7
        changed = time.monotonic()
        ros.spin_for(0.5)
        assert {c.thrust for c in peer.messages('SET_ATTITUDE_TARGET', since=changed + 0.1)} \
            == {1.0}, 'thrust 1.4 not clamped to 1'
        assert ros.spin_until(lambda: 'thrust clamped' in read_log(proc), 3.0)
        assert shows_pose(imu, other_pose)
        assert not shows_pose(imu, peer.q_wxyz)  # the peer's own system 1 is ignored


# ----- signing ------------------------------------------------------------------------------

def test_signing_required_drops_and_counts_unsigned_and_badly_signed(ros_processes, tmp_path):
    key_file = tmp_path / 'bridge.key'
    key_file.write_text(KEY.hex() + '\n')
    port = free_port()
    with MavlinkPeer('udp', port=port) as peer, RosClient(167) as ros:
        peer.sign_outgoing(KEY)
        proc = start_bridge(ros_processes, 167, f'udpin:{LOCALHOST}:{port}',
                            signing_key_file=str(key_file), signing_required=True)
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros)
        wait_streaming(ros, peer, proc)

        command = peer.messages('SET_ATTITUDE_TARGET')[-1]
        assert command.get_header().incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED
        checker = mavlink.MAVLink(None)
        checker.signing.secret_key = KEY
        assert checker.parse_buffer(bytearray(command.get_msgbuf()))[0]._signed

        unsigned, forger = peer.encoder(1, 1), peer.encoder(1, 1)
        forger.signing.secret_key, forger.signing.sign_outgoing = bytes(32), True
        forger.signing.link_id = 1
        forger.signing.timestamp = signing_timestamp() + 10 ** 8  # from the future
        unsigned_pose, forged_pose = ned_q(0.5, 0.0, 0.0), ned_q(-0.5, 0.0, 0.0)
        attack = time.monotonic()

        def attacks():
            peer.send(peer.attitude_quaternion(unsigned_pose, mav=unsigned), unsigned)
            peer.send(unsigned.command_long_encode(1, 191, 400, 0, 0, 0, 0, 0, 0, 0, 0),
                      unsigned)
            peer.send(peer.attitude_quaternion(forged_pose, mav=forger), forger)

        peer.every(0.02, attacks)
        ros.spin_for(1.5)
        peer.stop_repeating()
        genuine = ned_q(0.1, 0.1, 0.1)
        after = time.monotonic()
        peer.set_attitude(genuine)
        assert ros.spin_until(lambda: shows_pose(imu, genuine, after), 3.0), read_log(proc)
        assert not shows_pose(imu, unsigned_pose) and not shows_pose(imu, forged_pose)
        assert len([t for t, _ in imu if t > attack]) > 50  # signed traffic kept flowing
        assert ros.spin_until(lambda: int(diagnostics[-1]['signing_rejected']) > 100, 3.0)
        assert int(diagnostics[-1]['bad_signatures']) > 30


# ----- link loss and reconnect (TCP) --------------------------------------------------------

def test_tcp_reconnects_with_backoff_after_refusal_eof_and_silence(ros_processes):
    port = free_port(socket.SOCK_STREAM)
    with RosClient(168) as ros:
        proc = start_bridge(ros_processes, 168, f'tcp:{LOCALHOST}:{port}', autopilot='ardupilot')
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros)
        assert ros.spin_until(lambda: diagnostics and int(diagnostics[-1]['connect_failures'])
                              >= 2, START_TIMEOUT_S), read_log(proc)
        with MavlinkPeer('tcp', port=port, autopilot='ardupilot') as peer:
            wait_streaming(ros, peer, proc)  # connected once the peer listens
            peer.drop_connection()
            assert ros.spin_until(lambda: peer.tcp_accepts >= 2, 5.0), read_log(proc)
            dropped = time.monotonic()
            assert ros.spin_until(
                lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=dropped)) > 10, 5.0)

            peer.pause('HEARTBEAT')
            silent = time.monotonic()
            assert ros.spin_until(lambda: peer.tcp_accepts >= 3, 5.0), read_log(proc)
            last = peer.arrivals('SET_ATTITUDE_TARGET')[-1]
            assert last - silent < FAST_LINK['heartbeat_timeout'] + 0.5
            peer.pause('HEARTBEAT', False)
            back = time.monotonic()
            assert ros.spin_until(
                lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=back)) > 10, 5.0)
        assert proc.poll() is None
        assert ros.spin_until(lambda: int(diagnostics[-1]['link_losses']) >= 2, 3.0)


# ----- end to end: peer -> bridge -> controller -> bridge -> peer --------------------------

def _ned_euler(q_wxyz):
    w, x, y, z = q_wxyz
    return frames.rotation_to_euler(Rotation.from_quat([x, y, z, w]))


def test_end_to_end_controller_drives_peer_toward_setpoint(ros_processes):
    """
    Peer attitude -> bridge -> controller -> bridge -> peer, over TCP and DDS.

    The peer is a plant in lockstep with the controller (one step per state message):
    each new SET_ATTITUDE_TARGET moves it to the commanded attitude and body rates, and
    it answers with its new state. A frame or field error anywhere on the way would
    feed the controller a wrong state; it must instead bring the peer to the setpoint,
    the way the core's own closed loop does.
    """
    setpoint_ros_rpy = (0.3, -0.2, math.pi / 2)  # REP 103: right wing down, nose up, north
    target = np.array(frames.ros_rpy_to_core_euler(setpoint_ros_rpy))
    assert target == pytest.approx((0.3, 0.2, 0.0))
    with MavlinkPeer('tcp', autopilot='ardupilot', lockstep=True) as peer, \
            RosClient(169) as ros:
        bridge = start_bridge(ros_processes, 169, f'tcp:{LOCALHOST}:{peer.port}',
                              autopilot='ardupilot', mask_mode='attitude_rates',
                              heartbeat_timeout=3.0)
        controller = ros_processes(
            # no delay compensation: it predicts a torque-driven plant, and the peer (like an
            # autopilot) follows the attitude and rate targets instead
            'controller', 169, params={'state_input': 'imu', 'setpoint_input': 'euler',
                                       'loop_mode': 'per_state', 'delay_compensation': False},
            ros_args=['-r', f'{topics.STATE_IMU}:={topics.AUTOPILOT_IMU}'])
        setpoint = ros.publisher(topics.SETPOINT_EULER, Vector3Stamped,
                                 topics.qos(topics.SETPOINT_EULER))

        def publish_setpoint():
            msg = Vector3Stamped()
            msg.vector.x, msg.vector.y, msg.vector.z = setpoint_ros_rpy
            setpoint.publish(msg)

        ros.node.create_timer(0.05, publish_setpoint)

        def error(q_wxyz):
            return float(np.max(np.abs(_ned_euler(q_wxyz) - target)))

        def logs():
            return f'bridge:\n{read_log(bridge)}\ncontroller:\n{read_log(controller)}'

        assert ros.spin_until(lambda: peer.messages('SET_ATTITUDE_TARGET'),
                              START_TIMEOUT_S), logs()
        initial = error(peer.q_wxyz)
        assert ros.spin_until(lambda: error(peer.q_wxyz) < 0.05, 20.0), \
            f'error {error(peer.q_wxyz):.3f} rad\n{logs()}'
        ros.spin_for(0.5)
        commands = peer.messages('SET_ATTITUDE_TARGET')
        assert initial > 0.25 and all(c.type_mask == 0 for c in commands)
        assert error(commands[-1].q) < 0.05
        first_move = next(c for c in commands if abs(c.body_roll_rate) > 1e-3)
        assert first_move.body_roll_rate > 0.0 and first_move.body_pitch_rate > 0.0
        # about 1 s of model time (100 steps of 10 ms), as in the core's simulation
        assert 30 < peer.lockstep_steps < 1000


# ----- invalid parameters -------------------------------------------------------------------

@pytest.mark.parametrize('bad, domain', [({'rate_hz': 1.0}, 170), ({'mask_mode': 'throttle'}, 171),
                                         ({'signing_required': True}, 172)])
def test_invalid_parameters_exit_with_code_2(ros_processes, bad, domain):
    proc = start_bridge(ros_processes, domain, f'udpin:{LOCALHOST}:{free_port()}', **bad)
    assert proc.wait(timeout=START_TIMEOUT_S) == 2, read_log(proc)
    assert next(iter(bad)) in read_log(proc)
