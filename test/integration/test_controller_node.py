"""
The controller node as an installed executable, over real DDS.

Each test starts ``$VIRTUAL_ENV/lib/flmpc_ros/controller`` on its own
ROS_DOMAIN_ID (120-130), LOCALHOST discovery only, and talks to it from an
rclpy node in the test process.
"""

import math
import os
import re
import subprocess
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.ros import frames, topics
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu
from std_msgs.msg import Bool
from support.ros_helpers import executable, imu_msg, LEVEL_QUAT, publish_rate, read_log
from support.ros_helpers import ros_client_factory_fixture, ros_processes_fixture  # noqa: F401
from support.ros_helpers import ros_environment, stop, vector_msg

pytestmark = pytest.mark.integration

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SETTINGS = load_controller_settings()
QUAD = load_quadrotor_params()
TS = SETTINGS['ts']
STATE_TIMEOUT = 0.1  # the node's default state_timeout_s
FAST_DIAGNOSTICS = {'diagnostics_period_s': 0.2}
START_TIMEOUT = 20.0  # node start-up plus DDS discovery
# test-side subscriptions keep everything: a reliable keep-last 10 could drop on a slow spin
KEEP_ALL = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTIC_KEYS = (
    'controller_type', 'steps', 'step_ms_mean', 'step_ms_p50', 'step_ms_p99',
    'step_ms_max', 'last_status', 'solver_failures', 'rejected_inputs', 'state_age_s',
    'safe_output_count', 'latency_ms_p50', 'latency_ms_p99', 'latency_ms_max',
    'statistics_samples', 'states_reused', 'delay_compensation_skipped', 'publish_stalls',
    'publish_stall_max_s', 'targets_published.attitude', 'targets_published.rate')
AT_REST = (0.0, 0.0, 0.0)


# ----- helpers -------------------------------------------------------------------------------


def stamp_ns(stamp) -> int:
    return Time.from_msg(stamp).nanoseconds


def torque_of(msg: WrenchStamped) -> np.ndarray:
    t = msg.wrench.torque
    return np.array([t.x, t.y, t.z])


def quaternion_msg(ros, q_xyzw, stamp=None) -> QuaternionStamped:
    msg = QuaternionStamped()
    msg.header.stamp = stamp or ros.node.get_clock().now().to_msg()
    q = msg.quaternion
    q.x, q.y, q.z, q.w = (float(v) for v in q_xyzw)
    return msg


def our_status(report: DiagnosticArray, name='/controller'):
    for status in report.status:
        if status.name == f'{name}: attitude controller':
            return status
    return None


def status_values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def latest_status(reports):
    statuses = [our_status(r) for r in reports]
    statuses = [s for s in statuses if s is not None]
    return statuses[-1] if statuses else None


def wait_for_status(ros, reports, predicate, timeout=5.0):
    """Spin until the latest diagnostic status satisfies ``predicate``; return it."""
    def ok():
        status = latest_status(reports)
        return status is not None and predicate(status)

    assert ros.spin_until(ok, timeout), f'last status: {latest_status(reports)}'
    return latest_status(reports)


def assert_all_finite_and_bounded(commands):
    assert commands
    for msg in commands:
        torque_frd = frames.body_flu_to_frd(torque_of(msg))
        assert np.all(np.isfinite(torque_frd)), msg
        assert np.all(torque_frd >= SETTINGS['torque_min'] - 1e-9), msg
        assert np.all(torque_frd <= SETTINGS['torque_max'] + 1e-9), msg
        assert msg.header.frame_id == 'base_link'


class Session:
    """The node under test and the test-side endpoints for one test."""

    def __init__(self, ros_processes, ros_client_factory, domain_id, **params):
        self.proc = ros_processes('controller', domain_id,
                                  params={**FAST_DIAGNOSTICS, **params})
        self.ros = ros = ros_client_factory(domain_id)
        self.commands = ros.collect(topics.TORQUE_COMMAND, WrenchStamped, KEEP_ALL)
        self.published = ros.collect_publish_times(topics.TORQUE_COMMAND, WrenchStamped,
                                                   KEEP_ALL)
        self.reports = ros.collect(topics.DIAGNOSTICS, DiagnosticArray, KEEP_ALL)
        self.attitude_targets = ros.collect(topics.ATTITUDE_TARGET, QuaternionStamped, KEEP_ALL)
        self.rate_targets = ros.collect(topics.RATE_TARGET, Vector3Stamped, KEEP_ALL)
        self.state_timer = None

    def publisher(self, topic, msg_type):
        pub = self.ros.publisher(topic, msg_type, topics.qos(topic, reliable_state=True))
        assert self.ros.wait_for_subscribers(pub, START_TIMEOUT), self.log()
        return pub

    def log(self):
        return read_log(self.proc)

    def wait_for_commands(self):
        assert self.ros.spin_until(lambda: self.commands, START_TIMEOUT), self.log()

    def set_setpoint_euler(self, rpy):
        pub = self.publisher(topics.SETPOINT_EULER, Vector3Stamped)
        pub.publish(vector_msg(self.ros, rpy))
        wait_for_status(self.ros, self.reports,
                        lambda s: status_values(s)['reference_source'] == 'setpoint')

    def stream_states(self, pub, period=TS):
        """Publish a hover state every ``period`` s from a timer on the test node."""
        self.state_timer = self.ros.node.create_timer(
            period, lambda: pub.publish(imu_msg(self.ros)))

    def stop_states(self):
        self.ros.node.destroy_timer(self.state_timer)


def first_commanded_step(session, pub, make_state_msg, tries=50):
    """Publish a state until a command answers one; return (state msg, command)."""
    sent = {}
    for _ in range(tries):
        msg = make_state_msg()
        pub.publish(msg)
        sent[stamp_ns(msg.header.stamp)] = msg
        if session.ros.spin_until(
                lambda: any(stamp_ns(c.header.stamp) in sent for c in session.commands), 0.2):
            answered = [c for c in session.commands if stamp_ns(c.header.stamp) in sent]
            return sent[stamp_ns(answered[0].header.stamp)], answered[0]
    pytest.fail('no command answered a state')


# ----- tests ---------------------------------------------------------------------------------


def test_first_command_matches_core_and_points_the_right_way(
        ros_processes, ros_client_factory):
    s = Session(ros_processes, ros_client_factory, 120, state_input='imu')
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.wait_for_commands()
    # before any state the node sends the safe output
    assert all(np.all(torque_of(c) == 0.0) for c in s.commands)
    rpy = (0.2, 0.0, 0.0)  # REP 103: roll right wing down by 0.2 rad, facing east
    s.set_setpoint_euler(rpy)

    state_msg, command = first_commanded_step(s, state_pub, lambda: imu_msg(s.ros))

    core = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    x = frames.ros_imu_to_core_state(LEVEL_QUAT, AT_REST)
    torque, info = core.step(x, frames.ros_rpy_to_core_euler(rpy))
    expected = frames.body_frd_to_flu(torque)
    np.testing.assert_allclose(torque_of(command), expected, rtol=0.0, atol=1e-6)
    assert expected[0] > 0.0 and torque_of(command)[0] > 0.0  # positive roll error
    assert command.header.stamp == state_msg.header.stamp

    assert s.ros.spin_until(lambda: any(
        m.header.stamp == command.header.stamp for m in s.attitude_targets) and any(
        m.header.stamp == command.header.stamp for m in s.rate_targets), 2.0)
    target = next(m for m in s.attitude_targets if m.header.stamp == command.header.stamp)
    q = target.quaternion
    predicted = frames.ros_quaternion_to_core_euler([q.x, q.y, q.z, q.w])
    np.testing.assert_allclose(predicted, info.predicted_attitude, atol=1e-6)
    assert target.header.frame_id == 'map'
    rate = next(m for m in s.rate_targets if m.header.stamp == command.header.stamp)
    np.testing.assert_allclose([rate.vector.x, rate.vector.y, rate.vector.z],
                               frames.body_frd_to_flu(info.predicted_rates), atol=1e-6)

    s.stream_states(state_pub)
    s.ros.spin_for(1.0)
    assert_all_finite_and_bounded(s.commands)
    assert sum(np.any(torque_of(c) != 0.0) for c in s.commands) > 20
    assert stop(s.proc) == 0, s.log()  # SIGINT is a clean shutdown
    assert 'Traceback' not in s.log(), s.log()


# Tests whose subject is not the watchdog run the node with state_timeout_s 0.5: with the
# default 0.1 s a pause of this process's state stream (it shares two cores with the node)
# trips the watchdog or makes a state stale on arrival, which those tests would miscount.
PAUSE_TOLERANT = {'state_timeout_s': 0.5}


def test_diagnostics_report_has_every_key(ros_processes, ros_client_factory):
    s = Session(ros_processes, ros_client_factory, 121, **PAUSE_TOLERANT)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.stream_states(state_pub)
    status = wait_for_status(s.ros, s.reports, lambda st: st.level == DiagnosticStatus.OK
                             and int(status_values(st)['steps']) > 10, timeout=START_TIMEOUT)
    values = status_values(status)
    assert sorted(set(DIAGNOSTIC_KEYS) - set(values)) == []
    assert status.hardware_id == 'flmpc_ros'
    assert values['controller_type'] == 'flmpc'
    assert values['last_status'] == 'solved'
    assert int(values['solver_failures']) == 0
    assert int(values['rejected_inputs']) == 0, (values, s.log())
    for key in ('step_ms_mean', 'step_ms_p50', 'step_ms_p99', 'step_ms_max'):
        assert 0.0 < float(values[key]) < 1e3, key
    assert float(values['step_ms_p50']) <= float(values['step_ms_max'])
    # the pieces of a cycle: each timed around its call, so the step's outer time holds
    # the controller's own step time, over the same steps
    pieces = ('convert', 'compensation', 'step', 'publish_torque', 'publish_targets')
    for piece in pieces:
        mean, p99 = float(values[f'cycle_us.{piece}']), float(values[f'cycle_us_p99.{piece}'])
        assert 0.0 < mean < 1e6 and 0.0 < p99 < 1e6, piece
    assert float(values['cycle_us.step']) >= 1e3 * float(values['step_ms_mean']) - 0.01
    later = wait_for_status(s.ros, s.reports,
                            lambda st: 'cycle_us.diagnostics' in status_values(st),
                            timeout=5.0)
    assert float(status_values(later)['cycle_us.diagnostics']) > 0.0
    assert 0.0 <= float(values['state_age_s']) < PAUSE_TOLERANT['state_timeout_s']
    assert values['reference_source'] == 'hold level at first yaw'


def test_latency_statistics_are_bounded_by_the_round_trip(ros_processes, ros_client_factory):
    """
    The node's receipt-to-publish latency of each state is at most this test's round trip.

    Each state is timed here from publish to the arrival of its torque; the node's own
    figure is a part of that interval, so its max and median cannot exceed the round
    trips'. A statistics_window change restarts the window (5 samples, not 8).
    """
    s = Session(ros_processes, ros_client_factory, 129, loop_mode='per_state',
                state_timeout_s=1.0)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    for _ in range(3):
        first_commanded_step(s, state_pub, lambda: imu_msg(s.ros))
    results = s.ros.set_parameters('/controller', {'statistics_window': 10})
    assert results[0].successful, results[0].reason
    round_trips = []
    for _ in range(5):
        sent = time.monotonic()
        msg = imu_msg(s.ros)
        pub_stamp = stamp_ns(msg.header.stamp)
        state_pub.publish(msg)
        assert s.ros.spin_until(lambda: any(
            stamp_ns(c.header.stamp) == pub_stamp for c in s.commands), 2.0), s.log()
        round_trips.append(1e3 * (time.monotonic() - sent))
    # a report stamped after the round trips: the last one before the window's restart can
    # also say 5 samples (the warm-up's states, sent again until one is answered)
    done_ns = s.ros.node.get_clock().now().nanoseconds

    def reported_after_the_round_trips():
        status = latest_status(r for r in s.reports if stamp_ns(r.header.stamp) >= done_ns)
        return status is not None and int(status_values(status)['statistics_samples']) == 5

    assert s.ros.spin_until(reported_after_the_round_trips, 5.0), latest_status(s.reports)
    values = status_values(latest_status(s.reports))
    assert 0.0 < float(values['latency_ms_max']) <= max(round_trips)
    assert float(values['latency_ms_p50']) <= float(np.median(round_trips))
    assert float(values['latency_ms_p50']) <= float(values['latency_ms_p99']) \
        <= float(values['latency_ms_max'])
    refused = s.ros.set_parameters('/controller', {'statistics_window': 5})
    assert not refused[0].successful and 'statistics_window' in refused[0].reason


def test_timer_steps_on_one_state_take_its_latency_once(ros_processes, ros_client_factory):
    """
    A state, then none: every tick answers it again, but its latency is taken once.

    The reference is this test's own count of the commands that carry the stamps of the
    states it sent and were published (DDS source time) before the report: one latency
    sample per state answered, every further answer counted in states_reused, exactly (the
    later answers' ages, up to 0.5 s, would pass for latency).
    """
    s = Session(ros_processes, ros_client_factory, 134, loop_mode='timer',
                state_timeout_s=1.0)
    # reports with their DDS source times: what the node had published when it reported
    reports = s.ros.collect_publish_times(topics.DIAGNOSTICS, DiagnosticArray, KEEP_ALL)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    sent = set()

    def answers():
        return [c for c in s.commands if stamp_ns(c.header.stamp) in sent]

    def counted(report):
        status = our_status(report)
        values = status_values(status) if status is not None else {}
        return int(values.get('statistics_samples', 0)) + int(values.get('states_reused', 0))

    for _ in range(50):  # until the node hears one (discovery)
        msg = imu_msg(s.ros)
        sent.add(stamp_ns(msg.header.stamp))
        state_pub.publish(msg)
        if s.ros.spin_until(answers, 0.2):
            break
    s.ros.spin_for(0.5)
    before = len(answers())
    assert before >= 10, before
    assert s.ros.spin_until(lambda: any(counted(r) >= before for _, r in reports), 5.0)
    reported_s, report = next((t, r) for t, r in reports if counted(r) >= before)
    values = status_values(our_status(report))
    # every command published before the report has arrived once a later one has (one
    # reliable writer delivers in order); the answers published by then are what it counted
    assert s.ros.spin_until(lambda: any(t > reported_s for t, _ in s.published), 5.0)
    after = [m for t, m in s.published if t <= reported_s and stamp_ns(m.header.stamp) in sent]
    answered = len({stamp_ns(c.header.stamp) for c in after})
    assert int(values['statistics_samples']) == answered, (values, answered)
    assert int(values['states_reused']) == len(after) - answered, (values, len(after))
    assert len(after) >= before, (len(after), before)


def test_sim_clock_jumping_back_does_not_upset_delay_compensation(
        ros_processes, ros_client_factory):
    """
    On sim time, /clock jumping back (sim_node's reset) voids the torques' send times.

    At t = 10 s one state is answered; /clock jumps to 0.5 s, a state there is answered;
    then a state stamped 0.45 s is older than every command sent since the jump. Had the
    send times before the jump been kept, its schedule would run 9.5 s, then 0.05 s, and
    the prediction would be refused (counted in delay_compensation_skipped). The state
    must instead be predicted, with every answer finite.
    """
    s = Session(ros_processes, ros_client_factory, 135, loop_mode='per_state',
                use_sim_time=True, state_timeout_s=1.0)
    clock_pub = s.ros.publisher(topics.CLOCK, Clock, topics.qos(topics.CLOCK))
    state_pub = s.publisher(topics.STATE_IMU, Imu)

    def at(seconds):
        msg = Clock()
        msg.clock = Time(nanoseconds=int(seconds * 1e9)).to_msg()
        clock_pub.publish(msg)
        s.ros.spin_for(0.2)  # the node's clock follows /clock

    def answered(seconds):
        stamp = int(seconds * 1e9)
        for _ in range(20):  # DDS discovery: repeat until the node hears one
            state_pub.publish(imu_msg(s.ros, rates_flu=(0.3, -0.2, 0.1), stamp_ns_value=stamp))
            if s.ros.spin_until(lambda: any(stamp_ns(c.header.stamp) == stamp
                                            for c in s.commands), 0.5):
                return
        pytest.fail(f'no command answered the state stamped {seconds} s\n{s.log()}')

    at(10.0)
    answered(10.0)
    at(0.5)
    answered(0.5)
    answered(0.45)
    for seconds in (0.7, 0.9, 1.1):  # the diagnostics timer runs on sim time too
        at(seconds)
    values = status_values(wait_for_status(
        s.ros, s.reports, lambda st: int(status_values(st)['steps']) >= 3))
    assert values['delay_compensation_skipped'] == '0', (values, s.log())
    assert_all_finite_and_bounded(s.commands)


def test_parameters_update_refuse_and_file_equals_defaults(ros_processes, ros_client_factory):
    ros_processes('controller', 122, namespace='/nofile')
    s = Session(ros_processes, ros_client_factory, 122)
    names = sorted(SETTINGS.raw())
    shipped = {k: list(v) if isinstance(v, tuple) else v for k, v in SETTINGS.raw().items()}
    assert s.ros.get_parameters('/nofile/controller', names, timeout=START_TIMEOUT) == shipped
    ros_processes('controller', 122, namespace='/file',
                  params_file=os.path.join(ROOT, 'config', 'flmpc.yaml'))
    assert s.ros.get_parameters('/file/controller', names, timeout=START_TIMEOUT) == shipped
    assert s.ros.get_parameters('/controller', names, timeout=START_TIMEOUT) == shipped

    new_q = [50.0, 2.0, 50.0, 2.0, 10.0, 2.0]
    [result] = s.ros.set_parameters('/controller', {'flmpc.q': new_q})
    assert result.successful, result.reason
    assert s.ros.get_parameters('/controller', ['flmpc.q'])['flmpc.q'] == new_q

    refused = {
        'control_horizon': (20, 'control_horizon'),
        'flmpc.q': ([-1.0, 1.0, 1.0, 1.0, 1.0, 1.0], 'flmpc.q'),
        'ts': (0.0, 'ts'),
        'prediction_horizon': (500, 'prediction_horizon'),  # refused by the ROS range
        'state_input': ('bogus', 'state_input'),
    }
    before = s.ros.get_parameters('/controller', list(refused))
    for name, (value, mentioned) in refused.items():
        [result] = s.ros.set_parameters('/controller', {name: value})
        assert not result.successful, name
        assert mentioned in result.reason, result.reason
    assert s.ros.get_parameters('/controller', list(refused)) == before

    # coupled parameters change together only atomically (SetParameters sets one by one)
    horizons = {'prediction_horizon': 5, 'control_horizon': 5}
    [result] = s.ros.set_parameters('/controller', {'prediction_horizon': 5})
    assert not result.successful and 'control_horizon' in result.reason
    result = s.ros.set_parameters_atomically('/controller', horizons)
    assert result.successful, result.reason
    assert s.ros.get_parameters('/controller', list(horizons)) == horizons


def command_rate(session, seconds=1.0):
    """Return the rate (Hz) the controller published at for ``seconds`` (DDS source stamps)."""
    since = time.time()
    session.ros.spin_for(seconds)
    return publish_rate(session.published, since, time.time())


def test_runtime_changes_rebuild_controller_and_timer(ros_processes, ros_client_factory):
    s = Session(ros_processes, ros_client_factory, 123)
    s.wait_for_commands()
    before = command_rate(s)  # safe outputs at 1 / ts = 100 Hz
    [result] = s.ros.set_parameters('/controller', {'ts': 0.02})
    assert result.successful, result.reason
    after = command_rate(s)
    assert 60.0 < before < 130.0 and 0.35 < after / before < 0.65, (before, after)

    [result] = s.ros.set_parameters('/controller', {'state_input': 'split'})
    assert result.successful, result.reason
    assert s.ros.spin_until(lambda: s.ros.node.count_subscribers(topics.STATE_RATES) == 1
                            and s.ros.node.count_subscribers(topics.STATE_IMU) == 0, 5.0), \
        (s.log(), s.ros.node.count_subscribers(topics.STATE_RATES),
         s.ros.node.count_subscribers(topics.STATE_IMU),
         s.ros.node.count_subscribers(topics.STATE_ATTITUDE))
    [result] = s.ros.set_parameters('/controller', {'state_input': 'imu'})
    assert result.successful, result.reason

    [result] = s.ros.set_parameters('/controller', {'controller_type': 'cascaded'})
    assert result.successful, result.reason
    wait_for_status(s.ros, s.reports,
                    lambda st: status_values(st)['controller_type'] == 'cascaded')
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.stream_states(state_pub)
    s.set_setpoint_euler((0.2, 0.0, 0.0))
    assert s.ros.spin_until(lambda: s.commands and torque_of(s.commands[-1])[0] > 0.0, 5.0), \
        (s.log(), [torque_of(c) for c in s.commands[-5:]], latest_status(s.reports))


# serial: it waits for an OK report from a controller fed at 100 Hz in real time; beside the
# other worker the states came up to 0.1 s old at its steps and the solver fell back in
# 70 of 387 steps, so no report was OK within 5 s (docs/testing.md)
@pytest.mark.serial
@pytest.mark.parametrize('loop_mode, domain_id', [('timer', 124), ('per_state', 204)])
def test_watchdog_zero_torque_error_and_recovery(ros_processes, ros_client_factory, loop_mode,
                                                 domain_id):
    # per_state: the loop timer is the watchdog only, restarted by every step; it must
    # still trip within a period of the timeout once the states stop
    s = Session(ros_processes, ros_client_factory, domain_id, loop_mode=loop_mode)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.set_setpoint_euler((0.2, 0.0, 0.0))
    sent = []

    def publish_state():
        sent.append(imu_msg(s.ros))
        state_pub.publish(sent[-1])

    s.state_timer = s.ros.node.create_timer(TS, publish_state)
    assert s.ros.spin_until(lambda: s.commands and torque_of(s.commands[-1])[0] > 0.0, 5.0)
    wait_for_status(s.ros, s.reports, lambda st: st.level == DiagnosticStatus.OK)

    s.stop_states()
    last = stamp_ns(sent[-1].header.stamp)
    assert s.ros.spin_until(
        lambda: any(stamp_ns(c.header.stamp) > last for c in s.commands), 2.0)
    first_safe = next(c for c in s.commands if stamp_ns(c.header.stamp) > last)
    assert np.all(torque_of(first_safe) == 0.0)
    delay = (stamp_ns(first_safe.header.stamp) - last) * 1e-9
    assert delay <= STATE_TIMEOUT + TS + 0.05, delay
    status = wait_for_status(s.ros, s.reports, lambda st: st.level == DiagnosticStatus.ERROR)
    assert 'state stale' in status.message

    # the first step after the gap is a fresh controller's: the memory of an incremental MPC
    # (z[k-1], v[k-1]) predates the gap, and zero torque, not v[k-1], was applied meanwhile
    _, command = first_commanded_step(s, state_pub, lambda: imu_msg(s.ros))
    x = frames.ros_imu_to_core_state(LEVEL_QUAT, AT_REST)
    reference = frames.ros_rpy_to_core_euler((0.2, 0.0, 0.0))
    fresh = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    expected = frames.body_frd_to_flu(fresh.step(x, reference)[0])
    np.testing.assert_allclose(torque_of(command), expected, rtol=0.0, atol=1e-6)
    remembering = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    for _ in range(30):
        remembered = frames.body_frd_to_flu(remembering.step(x, reference)[0])
    assert np.max(np.abs(remembered - expected)) > 0.1  # so the comparison tells them apart

    s.commands.clear()
    s.stream_states(state_pub)
    assert s.ros.spin_until(lambda: s.commands and torque_of(s.commands[-1])[0] > 0.0, 5.0)
    wait_for_status(s.ros, s.reports, lambda st: st.level != DiagnosticStatus.ERROR)
    assert_all_finite_and_bounded(s.commands)
    # each trip and each recovery is logged once, in turn: at least the start-up (no state
    # yet) and the stop (a stall of this process's state timer could add a pair)
    log = s.log()
    events = re.findall(r'watchdog tripped|control resumed after', log)
    assert len(events) >= 4 and events == ['watchdog tripped', 'control resumed after'] * (
        len(events) // 2), log
    assert 'watchdog tripped (no state received yet > state_timeout_s 0.1 s)' in log


def test_targets_go_out_every_divisor_steps_and_only_while_subscribed(
        ros_processes, ros_client_factory):
    s = Session(ros_processes, ros_client_factory, 205, loop_mode='per_state',
                reliable_state=True, target_divisor=4, **PAUSE_TOLERANT)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    assert s.ros.wait_for_publishers(topics.RATE_TARGET, START_TIMEOUT)
    sent = []
    for _ in range(120):
        sent.append(imu_msg(s.ros))
        state_pub.publish(sent[-1])
        s.ros.spin_for(0.01)
    answered = {stamp_ns(m.header.stamp) for m in sent}
    assert s.ros.spin_until(lambda: len(s.commands) >= 120, 10.0), s.log()
    commands = [stamp_ns(c.header.stamp) for c in s.commands
                if stamp_ns(c.header.stamp) in answered]
    assert s.ros.spin_until(lambda: len(s.rate_targets) >= len(commands) // 4, 5.0)
    # every 4th step's targets, carrying that step's state stamp, in order
    for targets in (s.attitude_targets, s.rate_targets):
        stamps = [stamp_ns(t.header.stamp) for t in targets]
        assert stamps == commands[commands.index(stamps[0])::4][:len(stamps)]
        assert len(stamps) in (len(commands) // 4, len(commands) // 4 + 1)
    # no subscriber on the rate target: it stops going out, the attitude target does not
    rate_subscription = next(sub for sub in s.ros.node.subscriptions
                             if sub.topic_name.endswith(topics.RATE_TARGET))
    s.ros.node.destroy_subscription(rate_subscription)
    s.ros.spin_for(1.0)  # the node sees the reader leave
    before = status_values(wait_for_status(s.ros, s.reports, lambda st: True))
    s.stream_states(state_pub)
    after = status_values(wait_for_status(
        s.ros, s.reports, lambda st: int(status_values(st)['steps']) >=
        int(before['steps']) + 40, timeout=5.0))
    s.stop_states()
    assert int(after['targets_published.attitude']) >= \
        int(before['targets_published.attitude']) + 9
    assert after['targets_published.rate'] == before['targets_published.rate']


def test_not_engaged_zero_torque_and_no_memory_then_control_starts_from_rest(
        ros_processes, ros_client_factory):
    # While autopilot/engaged says the autopilot does not fly the output, an incremental
    # MPC must not build on torques nobody applied: each step is a fresh controller's, its
    # torque goes out as zero and its targets as they are. Once engaged, the steps are
    # those of a controller starting at rest. The in-process controller is the reference;
    # delay compensation is off so that a step depends on the state and the memory only.
    s = Session(ros_processes, ros_client_factory, 213, loop_mode='per_state',
                reliable_state=True, delay_compensation=False, **PAUSE_TOLERANT)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    engaged_pub = s.ros.publisher(topics.AUTOPILOT_ENGAGED, Bool,
                                  topics.qos(topics.AUTOPILOT_ENGAGED))
    rpy = (0.2, 0.0, 0.0)
    s.set_setpoint_euler(rpy)
    wait_for_status(s.ros, s.reports,
                    lambda st: status_values(st)['autopilot_engaged'] == 'unknown')

    def answered(count):
        """Step on ``count`` states, one at a time; return their commands and rate targets."""
        commands, rates = [], []
        for _ in range(count):  # one state at a time: each step's memory is known
            msg = imu_msg(s.ros)
            state_pub.publish(msg)
            assert s.ros.spin_until(lambda: any(
                c.header.stamp == msg.header.stamp for c in s.commands) and any(
                r.header.stamp == msg.header.stamp for r in s.rate_targets), 2.0), s.log()
            commands.append(next(torque_of(c) for c in s.commands
                                 if c.header.stamp == msg.header.stamp))
            rates.append(next([r.vector.x, r.vector.y, r.vector.z] for r in s.rate_targets
                              if r.header.stamp == msg.header.stamp))
        return np.array(commands), np.array(rates)

    engaged_pub.publish(Bool(data=False))
    wait_for_status(s.ros, s.reports,
                    lambda st: status_values(st)['autopilot_engaged'] == 'False')
    held, held_rates = answered(5)
    x = frames.ros_imu_to_core_state(LEVEL_QUAT, AT_REST)
    reference = frames.ros_rpy_to_core_euler(rpy)
    fresh = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    _, fresh_info = fresh.step(x, reference)
    np.testing.assert_array_equal(held, np.zeros((5, 3)))
    np.testing.assert_allclose(
        held_rates, np.tile(frames.body_frd_to_flu(fresh_info.predicted_rates), (5, 1)),
        rtol=0.0, atol=1e-6)

    engaged_pub.publish(Bool(data=True))
    wait_for_status(s.ros, s.reports,
                    lambda st: status_values(st)['autopilot_engaged'] == 'True')
    flown, _ = answered(8)
    from_rest = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    expected = np.array([frames.body_frd_to_flu(from_rest.step(x, reference)[0])
                         for _ in range(8)])
    np.testing.assert_allclose(flown, expected, rtol=0.0, atol=1e-6)
    assert np.max(np.abs(expected[-1] - expected[0])) > 0.1  # the steps build on each other
    values = status_values(wait_for_status(
        s.ros, s.reports, lambda st: int(status_values(st)['steps']) >= 13))
    assert int(values['steps_not_engaged']) == 5, values


def test_watchdog_judges_the_stamp_not_only_the_arrival(ros_processes, ros_client_factory):
    """
    A state stamped 80 ms ago (timeout 100 ms) is fresh for only ~20 ms after it arrives.

    Judged by its arrival alone it would be answered for 100 ms, about ten ticks; judged
    by its stamp too, one to three ticks answer it (none if it arrives stale, and then it is
    refused and counted). 80 ms, not 90: a 10 ms window is one tick period, so a state
    accepted on arrival could go stale before the next tick and be neither answered nor
    refused. A state stamped 1 s ago is refused and counted, the last good
    state kept.
    """
    s = Session(ros_processes, ros_client_factory, 130, loop_mode='timer')
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.set_setpoint_euler((0.2, 0.0, 0.0))
    s.stream_states(state_pub)
    assert s.ros.spin_until(lambda: s.commands and torque_of(s.commands[-1])[0] > 0.0, 5.0)
    s.stop_states()
    s.ros.spin_for(2 * STATE_TIMEOUT)  # the watchdog has tripped: safe outputs only
    now_ns = s.ros.node.get_clock().now().nanoseconds
    late = imu_msg(s.ros, stamp_ns_value=now_ns - int(0.08e9))
    state_pub.publish(late)
    s.ros.spin_for(3 * STATE_TIMEOUT)
    answers = [c for c in s.commands if c.header.stamp == late.header.stamp]
    values = status_values(wait_for_status(
        s.ros, s.reports, lambda st: st.level == DiagnosticStatus.ERROR))
    refused = int(values.get('rejected_inputs.state_stale_stamp', 0))
    assert (1 <= len(answers) <= 3 and refused == 0) or (not answers and refused == 1), \
        (len(answers), values)

    old = imu_msg(s.ros, stamp_ns_value=s.ros.node.get_clock().now().nanoseconds - int(1e9))
    state_pub.publish(old)
    values = status_values(wait_for_status(
        s.ros, s.reports,
        lambda st: int(status_values(st).get('rejected_inputs.state_stale_stamp', 0))
        == refused + 1))
    assert not any(c.header.stamp == old.header.stamp for c in s.commands)
    assert s.proc.poll() is None, s.log()


def test_malformed_inputs_rejected_and_counted(ros_processes, ros_client_factory):
    s = Session(ros_processes, ros_client_factory, 125, **PAUSE_TOLERANT)
    state_pub = s.publisher(topics.STATE_IMU, Imu)
    s.set_setpoint_euler((0.2, 0.0, 0.0))
    s.stream_states(state_pub)
    assert s.ros.spin_until(lambda: s.commands and torque_of(s.commands[-1])[0] > 0.0, 5.0)
    nan, inf = math.nan, math.inf

    def no_orientation():
        msg = imu_msg(s.ros)
        msg.orientation_covariance[0] = -1.0  # sensor_msgs: orientation not provided
        return msg

    bad_states = [
        (lambda: imu_msg(s.ros, q_xyzw=(nan, 0.0, 0.0, 1.0)), 'state_non_finite'),  # NaN
        (lambda: imu_msg(s.ros, rates_flu=(0.0, inf, 0.0)), 'state_non_finite'),    # Inf rate
        (lambda: imu_msg(s.ros, q_xyzw=(0.0, 0.0, 0.0, 0.0)), 'state_bad_quaternion'),  # zero
        (lambda: imu_msg(s.ros, q_xyzw=(0.0, 0.0, 0.0, 2.0)), 'state_bad_quaternion'),  # not unit
        (no_orientation, 'state_missing_field'),
    ]

    def rejected(status, reason):
        return int(status_values(status).get(f'rejected_inputs.{reason}', 0)) if status else 0

    # one at a time, each counted before the next (and built when sent, so none is stale):
    # the node's state reader keeps 5 samples (sensor-data QoS) beside the 100 Hz stream,
    # and a burst of five could lose one before the node took it
    for make_msg, reason in bad_states:
        before = rejected(latest_status(s.reports), reason)
        state_pub.publish(make_msg())
        wait_for_status(s.ros, s.reports, lambda st: rejected(st, reason) > before)
    s.publisher(topics.SETPOINT_EULER, Vector3Stamped).publish(vector_msg(s.ros, (nan, 0, 0)))

    def counted(status):
        v = status_values(status)
        return (int(v.get('rejected_inputs.state_non_finite', 0)) >= 2
                and int(v.get('rejected_inputs.state_bad_quaternion', 0)) >= 2
                and int(v.get('rejected_inputs.setpoint_non_finite', 0)) >= 1
                and int(v.get('rejected_inputs.state_missing_field', 0)) >= 1)

    values = status_values(wait_for_status(s.ros, s.reports, counted))
    per_reason = sum(int(v) for k, v in values.items() if k.startswith('rejected_inputs.'))
    assert int(values['rejected_inputs']) == per_reason >= 6
    s.ros.spin_for(0.3)
    assert s.proc.poll() is None, s.log()
    assert torque_of(s.commands[-1])[0] > 0.0  # still tracking the last good setpoint
    assert_all_finite_and_bounded(s.commands)
    for msg in s.attitude_targets + s.rate_targets:
        numbers = [getattr(msg.quaternion if hasattr(msg, 'quaternion') else msg.vector, f)
                   for f in ('x', 'y', 'z')]
        assert np.all(np.isfinite(numbers))


def test_split_state_quaternion_setpoint_lockstep(ros_processes, ros_client_factory):
    # delay compensation off: this checks the adapter's conversions against the core exactly;
    # state_timeout_s 1.0: a pause of this process between two states must not trip the
    # watchdog, whose reset would leave the node's controller and the core's apart
    s = Session(ros_processes, ros_client_factory, 126, state_input='split',
                setpoint_input='quaternion', loop_mode='per_state', reliable_state=True,
                delay_compensation=False, state_timeout_s=1.0)
    attitude_pub = s.publisher(topics.STATE_ATTITUDE, QuaternionStamped)
    rates_pub = s.publisher(topics.STATE_RATES, Vector3Stamped)
    setpoint = (0.0, math.sin(0.1), 0.0, math.cos(0.1))  # REP 103 pitch +0.2 rad: nose down
    s.publisher(topics.SETPOINT_ATTITUDE, QuaternionStamped).publish(
        quaternion_msg(s.ros, setpoint))
    wait_for_status(s.ros, s.reports,
                    lambda st: status_values(st)['reference_source'] == 'setpoint')

    core = make_controller(SETTINGS['controller_type'], SETTINGS, QUAD)
    reference = frames.ros_quaternion_to_core_euler(setpoint)
    q_state, rates_flu = (0.0, 0.0, math.sin(0.25), math.cos(0.25)), (0.01, -0.02, 0.03)
    x = np.concatenate((frames.ros_quaternion_to_core_euler(q_state),
                        frames.body_flu_to_frd(rates_flu)))
    for k in range(20):
        stamp = s.ros.node.get_clock().now().to_msg()
        attitude_pub.publish(quaternion_msg(s.ros, q_state, stamp))
        rates = vector_msg(s.ros, rates_flu)
        rates.header.stamp = stamp
        rates_pub.publish(rates)
        assert s.ros.spin_until(lambda: any(c.header.stamp == stamp for c in s.commands), 2.0)
        [command] = [c for c in s.commands if c.header.stamp == stamp]  # one step per state
        torque, _ = core.step(x, reference)
        np.testing.assert_allclose(torque_of(command), frames.body_frd_to_flu(torque),
                                   rtol=0.0, atol=1e-6, err_msg=f'step {k}')
        if k == 0:
            assert torque_of(command)[1] > 0.0  # positive ROS pitch error: +y torque in FLU
    assert_all_finite_and_bounded(s.commands)


def test_help_exits_zero_without_starting_ros():
    # rclpy.init would fail on the missing params file: exit 0 proves ROS never started
    result = subprocess.run(
        [str(executable('controller')), '--help', '--ros-args', '--params-file',
         '/nonexistent/flmpc.yaml'],
        env=ros_environment(127), capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith('usage: controller')
    for name in ('state_input', 'loop_mode', 'flmpc.q', 'torque_max'):
        assert name in result.stdout


def test_invalid_start_up_parameters_exit_non_zero(ros_processes):
    proc = ros_processes('controller', 128, params={'control_horizon': 20})
    assert proc.wait(timeout=30) == 2  # every node: 2 = invalid parameters
    assert 'control_horizon' in read_log(proc)
