"""
Fault injection: bad inputs, dying neighbours and floods, over real DDS and UDP.

Every test starts real processes on its own ROS_DOMAIN_ID (180-199) with
LOCALHOST discovery; MAVLink runs on 127.0.0.1 only. Every loop is bounded.
The wrong-system-id and signing cases are in test_mavlink_bridge.py and are
not repeated here; the garbage case there is small, the one here is 1 MiB.
"""

import bisect
import math
import os
import re
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from flmpc_ros.core.config import load_controller_settings
from flmpc_ros.ros import frames, topics
from geometry_msgs.msg import Vector3Stamped, WrenchStamped
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import Imu
from support.mavlink_peer import MavlinkPeer
from support.ros_helpers import imu_msg, publish_rate, read_log, RosClient, start_node, stop
from support.ros_helpers import ros_client_factory_fixture, ros_processes_fixture  # noqa: F401
from support.ros_helpers import vector_msg
from test_mavlink_bridge import bridge_diagnostics, FAST_LINK, free_port, LOCALHOST, ned_q
from test_mavlink_bridge import RATE_HZ, SETPOINT_TIMEOUT_S, SetpointSource, shows_pose

pytestmark = pytest.mark.integration

SETTINGS = load_controller_settings()
TS = SETTINGS['ts']
TORQUE_MIN = np.asarray(SETTINGS['torque_min'], dtype=float)
TORQUE_MAX = np.asarray(SETTINGS['torque_max'], dtype=float)
STATE_TIMEOUT = 0.1  # the controller's default state_timeout_s
START_TIMEOUT = 20.0
FAST_DIAGNOSTICS = {'diagnostics_period_s': 0.2}
KEEP_ALL = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


# ----- helpers -------------------------------------------------------------------------------


def stamp_ns(stamp) -> int:
    return Time.from_msg(stamp).nanoseconds


def torque_of(msg: WrenchStamped) -> np.ndarray:
    t = msg.wrench.torque
    return np.array([t.x, t.y, t.z])


def is_safe(msg: WrenchStamped) -> bool:
    return bool(np.all(torque_of(msg) == 0.0))


def assert_finite_and_bounded(commands):
    assert commands
    for msg in commands:
        torque_frd = frames.body_flu_to_frd(torque_of(msg))
        assert np.all(np.isfinite(torque_frd)), msg
        assert np.all(torque_frd >= TORQUE_MIN - 1e-9), msg
        assert np.all(torque_frd <= TORQUE_MAX + 1e-9), msg


def controller_values(reports, name='/controller') -> list:
    """Return the diagnostic values of the controller, one dict per report."""
    found = []
    for report in reports:
        for status in report.status:
            if status.name == f'{name}: attitude controller':
                found.append({kv.key: kv.value for kv in status.values})
    return found


def kill(proc):
    """SIGKILL the process group of a process this test started, and reap it."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5.0)


class Controller:
    """A controller process and the test-side endpoints around it."""

    def __init__(self, ros_processes, ros_client_factory, domain_id, **params):
        self.proc = ros_processes('controller', domain_id,
                                  params={**FAST_DIAGNOSTICS, **params})
        self.ros = ros = ros_client_factory(domain_id)
        self.commands = ros.collect(topics.TORQUE_COMMAND, WrenchStamped, KEEP_ALL,
                                    with_time=True)
        self.reports = ros.collect(topics.DIAGNOSTICS, DiagnosticArray, KEEP_ALL)
        self.published_reports = ros.collect_publish_times(topics.DIAGNOSTICS,
                                                           DiagnosticArray, KEEP_ALL)
        self.reliable = bool(params.get('reliable_state', False))
        # (DDS source timestamp in s = when the controller published, msg): what the
        # controller did, whatever this process's own delivery and scheduling delays
        self.published = ros.collect_publish_times(topics.TORQUE_COMMAND, WrenchStamped,
                                                   KEEP_ALL)

    def log(self):
        return read_log(self.proc)

    def state_publisher(self, qos=None):
        qos = qos or topics.qos(topics.STATE_IMU, reliable_state=self.reliable)
        pub = self.ros.publisher(topics.STATE_IMU, Imu, qos)
        assert self.ros.wait_for_subscribers(pub, START_TIMEOUT), self.log()
        return pub

    def setpoint(self, rpy):
        pub = self.ros.publisher(topics.SETPOINT_EULER, Vector3Stamped,
                                 topics.qos(topics.SETPOINT_EULER))
        assert self.ros.wait_for_subscribers(pub, START_TIMEOUT), self.log()
        pub.publish(vector_msg(self.ros, rpy))
        assert self.ros.spin_until(
            lambda: any(v.get('reference_source') == 'setpoint'
                        for v in controller_values(self.reports)), 5.0), self.log()
        return pub

    def messages(self, since=-math.inf):
        return [m for t, m in self.commands if t >= since]

    def latest_values(self):
        values = controller_values(self.reports)
        return values[-1] if values else None

    def wait_values(self, predicate, timeout=5.0):
        def ok():
            values = self.latest_values()
            return values is not None and predicate(values)

        assert self.ros.spin_until(ok, timeout), f'{self.latest_values()}\n{self.log()}'
        return self.latest_values()


# ----- state fuzzing -------------------------------------------------------------------------

# a stamp older than state_timeout_s is refused (stale); one ahead of the clock is accepted
MALFORMED = ('nan', 'inf', 'zero_quaternion', 'non_unit_quaternion', 'missing_field',
             'past_stamp')
VALID = ('valid', 'future_stamp', 'zero_stamp', 'empty_frame', 'huge_rates')
REASON = {'nan': 'state_non_finite', 'inf': 'state_non_finite',
          'zero_quaternion': 'state_bad_quaternion',
          'non_unit_quaternion': 'state_bad_quaternion', 'missing_field': 'state_missing_field',
          'past_stamp': 'state_stale_stamp'}


def random_unit_quaternion(rng, max_angle=0.6):
    rpy = rng.uniform(-max_angle, max_angle, size=3)
    return frames.core_euler_to_ros_quaternion(rpy)


def fuzz_message(ros, rng, kind, now_ns):
    """Build one generated Imu of ``kind``; stamps are unique (now_ns is per message)."""
    q = random_unit_quaternion(rng)
    rates = rng.uniform(-2.0, 2.0, size=3)
    stamp, frame_id = now_ns, 'base_link'
    if kind == 'nan':
        values = np.concatenate((q, rates))
        values[rng.integers(0, 7)] = math.nan
        q, rates = values[:4], values[4:]
    elif kind == 'inf':
        values = np.concatenate((q, rates))
        values[rng.integers(0, 7)] = rng.choice((math.inf, -math.inf))
        q, rates = values[:4], values[4:]
    elif kind == 'zero_quaternion':
        q = np.zeros(4)
    elif kind == 'non_unit_quaternion':
        scale = rng.choice((rng.uniform(0.0, 0.98), rng.uniform(1.02, 1e6)))
        q = q * scale
    elif kind == 'past_stamp':
        stamp = now_ns - int(rng.uniform(1.0, 1e6) * 1e9)
    elif kind == 'future_stamp':
        stamp = now_ns + int(rng.uniform(1.0, 1e6) * 1e9)
    elif kind == 'zero_stamp':
        stamp = 0
    elif kind == 'empty_frame':
        frame_id = ''
    elif kind == 'huge_rates':
        rates = rng.choice((-1.0, 1.0), size=3) * 10.0 ** rng.uniform(3.0, 300.0, size=3)
    msg = imu_msg(ros, q, rates, stamp_ns_value=max(stamp, 0), frame_id=frame_id)
    if kind == 'missing_field':
        if rng.integers(0, 2):
            msg.orientation_covariance[0] = -1.0
        else:
            msg.angular_velocity_covariance[0] = -1.0
    return msg


def test_state_fuzzing_10000_messages_counted_and_torque_bounded(
        ros_processes, ros_client_factory):
    rng = np.random.default_rng(180)
    # state_timeout_s 0.5: a valid state stamped now that reaches the node 0.1 s later (a
    # stall of a loaded machine) would be refused as stale and miscounted; the stale kind
    # here is 1 s old or more, so the counts asserted do not depend on the timeout
    c = Controller(ros_processes, ros_client_factory, 180, loop_mode='per_state',
                   reliable_state=True, state_timeout_s=0.5)
    pub = c.state_publisher(KEEP_ALL)
    c.setpoint((0.2, -0.1, 0.3))
    kinds = MALFORMED + VALID
    weights = np.array([2, 2, 1, 2, 1, 1, 4, 1, 1, 1, 2], dtype=float)
    sent = dict.fromkeys(kinds, 0)
    total, batch = 10_000, 4
    last_ns = 0
    sentinel_ns = []
    for start in range(0, total, batch):
        for k in range(start, min(start + batch, total)):
            kind = kinds[rng.choice(len(kinds), p=weights / weights.sum())]
            sent[kind] += 1
            # now, and unique: a fresh stamp for every message
            last_ns = max(c.ros.node.get_clock().now().nanoseconds, last_ns + 1)
            pub.publish(fuzz_message(c.ros, rng, kind, last_ns))
        # a valid state ends each batch; its answer means the batch was taken: the
        # controller's reader keeps only 5 samples, so never more than that in flight
        stamp = last_ns = max(c.ros.node.get_clock().now().nanoseconds, last_ns + 1)
        sentinel_ns.append(stamp)
        pub.publish(imu_msg(c.ros, stamp_ns_value=stamp))
        assert c.ros.spin_until(
            lambda: any(stamp_ns(m.header.stamp) == stamp for _, m in c.commands[-3:]),
            5.0), \
            f'no answer to batch at {start}\n{c.log()}'
    c.ros.spin_for(0.3)
    assert c.proc.poll() is None, c.log()
    commands = c.messages()
    assert_finite_and_bounded(commands)
    # every valid state (including the sentinels) was answered once
    answered = {stamp_ns(m.header.stamp) for m in commands}
    assert set(sentinel_ns) <= answered

    expected = {}
    for kind in MALFORMED:
        expected[REASON[kind]] = expected.get(REASON[kind], 0) + sent[kind]
    malformed = sum(expected.values())
    valid = total - malformed + len(sentinel_ns)

    def counted(values):
        return int(values['steps']) + int(values['controller_errors']) \
            + int(values['non_finite_outputs']) + int(values['rejected_inputs']) \
            >= valid + malformed

    values = c.wait_values(counted, timeout=10.0)
    assert int(values['rejected_inputs']) == malformed, (values, sent)
    for reason, count in expected.items():
        assert int(values.get(f'rejected_inputs.{reason}', 0)) == count, (reason, values)
    assert int(values['steps']) + int(values['controller_errors']) \
        + int(values['non_finite_outputs']) == valid, values
    # a state with rates of 1e300 has no prediction: compensation is skipped (and counted),
    # and the controller's own fallback answers it; no step fails
    assert 0 < int(values['delay_compensation_skipped']) <= sent['huge_rates'], values
    assert int(values['controller_errors']) == 0, values
    assert 'Traceback' not in c.log(), c.log()


# ----- controller edge cases -----------------------------------------------------------------


def stream_states(c, pub, make_msg, period=TS):
    return c.ros.node.create_timer(period, lambda: pub.publish(make_msg()))


def test_solver_failure_injected_counted_bounded_and_recovers(ros_processes, ros_client_factory):
    # no delay compensation: it predicts the held state forward with the last (saturated)
    # torque, past the hard rate bounds, so some QPs are infeasible without any injection;
    # state_timeout_s 0.5: a pause of this process's state stream must not trip the watchdog
    # (its safe output would pass for a step that was not solved). No recovery supervisor:
    # this is the MPC's own fallback; a streak of failures on this frozen state, 1.5 rad
    # from the setpoint, would hand the vehicle to the recovery law for good (its hand-back
    # needs the attitude near the reference), which test_recovery and test_tumble cover.
    c = Controller(ros_processes, ros_client_factory, 181, delay_compensation=False,
                   state_timeout_s=0.5, **{'recovery.enabled': False})
    pub = c.state_publisher()
    # far from the setpoint: the torque bounds are active, so the QP needs iterations
    stream_states(c, pub, lambda: imu_msg(c.ros, rates_flu=(0.3, -0.3, 0.2)))
    c.setpoint((0.8, -0.8, 1.5))
    c.wait_values(lambda v: int(v['steps']) > 20, START_TIMEOUT)
    assert int(c.latest_values()['solver_failures']) == 0

    [result] = c.ros.set_parameters('/controller', {'daqp.iter_limit': 1})
    assert result.successful, result.reason
    injected = time.monotonic()
    c.wait_values(lambda v: int(v['solver_failures']) > 20)
    [result] = c.ros.set_parameters('/controller', {'daqp.iter_limit': 1000})
    assert result.successful, result.reason
    c.ros.spin_for(0.5)  # a report or two with the old counter may still be in flight
    before = int(c.latest_values()['solver_failures'])
    steps_before = int(c.latest_values()['steps'])
    c.ros.spin_for(1.0)
    values = c.latest_values()
    assert int(values['solver_failures']) == before, values
    assert int(values['steps']) > steps_before + 50, values
    assert values['last_status'] == 'solved', values
    during = c.messages(since=injected)
    assert_finite_and_bounded(during)
    assert sum(not is_safe(m) for m in during) > 50
    assert c.proc.poll() is None, c.log()


@pytest.mark.parametrize('theta_deg', [89.9, -89.9, 95.0, -95.0])
def test_attitude_near_and_beyond_singularity_bounded(
        ros_processes, ros_client_factory, theta_deg):
    domain = {89.9: 182, -89.9: 183, 95.0: 184, -95.0: 185}[theta_deg]
    c = Controller(ros_processes, ros_client_factory, domain, loop_mode='per_state',
                   reliable_state=True)
    pub = c.state_publisher()
    c.setpoint((0.0, 0.0, 0.0))
    q, _ = frames.core_state_to_ros_imu([0.1, math.radians(theta_deg), 0.2, 0.3, -0.2, 0.1])
    # one state in flight at a time: the reliable reader keeps only 5 samples, so states sent
    # on a timer could be overwritten unanswered while the node is descheduled
    for k in range(50):
        msg = imu_msg(c.ros, q, (0.3, 0.2, -0.1))
        stamp = stamp_ns(msg.header.stamp)
        pub.publish(msg)
        assert c.ros.spin_until(
            lambda: any(stamp_ns(m.header.stamp) == stamp for m in c.messages()[-3:]), 5.0), \
            f'state {k} not answered\n{c.log()}'
    assert_finite_and_bounded(c.messages())
    values = c.wait_values(lambda v: int(v['steps']) >= 50)
    assert int(values['non_finite_outputs']) == 0, values
    assert c.proc.poll() is None, c.log()


PARAMETER_NAMES = ('ts', 'prediction_horizon', 'control_horizon', 'torque_min', 'torque_max',
                   'flmpc.q', 'flmpc.r', 'controller_type', 'daqp.iter_limit', 'rate_max')
BAD_SINGLE = [
    {'ts': 0.0}, {'ts': -0.01}, {'ts': math.nan}, {'ts': math.inf}, {'ts': 'fast'}, {'ts': 1},
    {'control_horizon': 20}, {'prediction_horizon': 0},
    {'torque_min': [0.5, 0.5, 0.5]}, {'torque_max': [-0.5, 1.0, 1.0]},
    {'torque_max': [1.0, math.nan, 1.0]}, {'torque_max': [1.0, 1.0]},
    {'flmpc.q': [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0]}, {'flmpc.r': [0.0, 0.001, 0.001]},
    {'flmpc.r': [math.nan, 0.001, 0.001]}, {'flmpc.q': [1.0] * 5},
    {'controller_type': 'pid'}, {'controller_type': 3}, {'daqp.iter_limit': 0},
    {'daqp.iter_limit': 1.5}, {'rate_max': [1.0, -1.0, 1.0]},
]
BAD_ATOMIC = [
    {'prediction_horizon': 5, 'control_horizon': 8},
    {'torque_min': [-1.0, -1.0, -1.0], 'torque_max': [-0.5, 1.0, 1.0]},
    {'ts': 0.02, 'flmpc.r': [-1.0, 1.0, 1.0]},
]


def test_parameter_fuzzing_refused_with_reason_node_keeps_old_values(
        ros_processes, ros_client_factory):
    c = Controller(ros_processes, ros_client_factory, 186)
    pub = c.state_publisher()
    stream_states(c, pub, lambda: imu_msg(c.ros))
    c.wait_values(lambda v: int(v['steps']) > 5, START_TIMEOUT)
    before = c.ros.get_parameters('/controller', PARAMETER_NAMES, timeout=START_TIMEOUT)
    accepted = []
    for values in BAD_SINGLE:
        [result] = c.ros.set_parameters('/controller', values)
        if result.successful or not result.reason:
            accepted.append((values, result.reason))
    for values in BAD_ATOMIC:
        result = c.ros.set_parameters_atomically('/controller', values)
        if result.successful or not result.reason:
            accepted.append((values, result.reason))
    assert not accepted, accepted
    assert c.ros.get_parameters('/controller', PARAMETER_NAMES) == before
    steps = int(c.latest_values()['steps'])
    since = time.time()
    c.ros.spin_for(0.5)
    # still at ts = 0.01: the rate the controller published at, from DDS source stamps (a
    # count of what arrived here in 0.5 s also counts a backlog this process drained late)
    rate = publish_rate(c.published, since, time.time())
    assert 70.0 < rate < 130.0, (rate, c.log())
    assert c.proc.poll() is None, c.log()
    c.wait_values(lambda v: int(v['steps']) > steps + 30)
    assert_finite_and_bounded(c.messages())


# ----- neighbour loss ------------------------------------------------------------------------


WATCHDOG_TRIP = re.compile(r'^\[WARN\] \[(\d+\.\d+)\] \[[^\]]*\]: watchdog tripped', re.M)


PUBLISH_STALL = re.compile(
    r'^\[WARN\] \[(\d+\.\d+)\] \[[^\]]*\]: \S+ publish blocked the loop for (\d+\.\d+) s',
    re.M)


def watchdog_trips(log: str, since: float) -> list:
    """Return the wall times (s) of the controller's watchdog trips logged since ``since``."""
    return [float(t) for t in WATCHDOG_TRIP.findall(log) if float(t) >= since]


def publish_stall_seconds(log: str, since: float, until: float) -> float:
    """Return how long the publishes that returned in [since, until] blocked the loop."""
    return sum(float(d) for t, d in PUBLISH_STALL.findall(log) if since <= float(t) <= until)


def arrival_gaps(c, since) -> str:
    arrivals = [t for t, _ in c.commands if t >= since - 0.05]
    gap = max(np.diff(arrivals)) if len(arrivals) > 1 else math.nan
    return f'{len(arrivals)} commands since, largest gap between arrivals {gap:.3f} s'


def test_sim_node_killed_and_restarted_five_times(ros_processes, ros_client_factory):
    c = Controller(ros_processes, ros_client_factory, 187)
    states = c.ros.collect(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU), with_time=True)
    setpoint_pub = c.setpoint((0.3, 0.0, 0.0))
    c.ros.node.create_timer(0.2, lambda: setpoint_pub.publish(vector_msg(c.ros, (0.3, 0, 0))))
    wall_minus_monotonic = time.time() - time.monotonic()
    delays, safe_after = [], []
    for cycle in range(5):
        started = time.monotonic()
        sim = ros_processes('sim_node', 187)
        assert c.ros.spin_until(lambda: any(t >= started for t, _ in states), START_TIMEOUT), \
            read_log(sim)
        returned = next(t for t, _ in states if t >= started)
        # The controller discovers the new sim_node on its own, at times seconds after this
        # process does (DDS discovery). Once a state reaches it, the next tick answers it
        # with that state's stamp (sim time = wall time here): measure from that stamp.
        assert c.ros.spin_until(lambda: any(
            t >= returned and not is_safe(m) for t, m in c.commands), 5.0), \
            f'cycle {cycle}: no control within 5 s of the state returning\n{c.log()}'
        resumed, answer = next((t, m) for t, m in c.commands if t >= returned and not is_safe(m))
        delays.append(resumed - (stamp_ns(answer.header.stamp) * 1e-9 - wall_minus_monotonic))
        c.ros.spin_for(0.3)
        # the watchdog can trip while kill() still reaps the process (0.1 s after the signal:
        # under load the reaping takes longer), so its trip is looked for from the signal on
        signalled = time.time()
        kill(sim)
        killed = time.time()
        limit = killed + STATE_TIMEOUT + TS + 0.03
        if not c.ros.spin_until(lambda: any(t >= limit + 0.1 for t, _ in c.published), 3.0):
            pytest.fail(f'cycle {cycle}: nothing published since the kill arrived in 3 s; '
                        f'{arrival_gaps(c, time.monotonic() - 3.0)}\n{c.log()}')
        # When control stopped is read from the controller's own log line (its logger's wall
        # clock), not from torques seen here: delivery to this process can stall for ~1 s
        # after a participant is SIGKILLed, and the torque writer's keep-last history then
        # overwrites what was published meanwhile, so the first safe torque seen here can
        # be seconds late while the controller was on time.
        log = c.log()
        trips = watchdog_trips(log, since=signalled)
        assert trips, f'cycle {cycle}: the watchdog did not trip after the kill\n{log}'
        first_seen = next((t for t, m in c.published if t >= killed and is_safe(m)), None)
        assert first_seen is not None, f'cycle {cycle}: no safe output after the kill'
        # Fast DDS 2.14 at times holds the publish for up to 1 s after a peer dies (its
        # discovery thread waits on the dead peer's shared-memory port under a lock the
        # publish needs: docs/reliability.md); the controller measures and logs that.
        stalled = publish_stall_seconds(log, killed, trips[0])
        safe_after.append((trips[0] - killed, first_seen - killed, stalled))
        # published times are DDS source timestamps: what arrived, arrived with its real time
        late_control = [t - killed for t, m in c.published if t >= limit and not is_safe(m)]
        assert not late_control, \
            f'cycle {cycle}: control published {late_control[:3]} s after the kill'
    assert max(delays) <= 1.0, delays
    # The last state arrived before the kill; 30 ms for delivery and scheduling. Only
    # time the middleware measurably held the loop in a publish is not the watchdog's.
    late = [trip for trip, _, stalled in safe_after
            if trip > STATE_TIMEOUT + TS + 0.03 + stalled]
    assert not late, \
        f'(watchdog trip, first safe torque seen, publish stall) after each kill: {safe_after}'
    assert_finite_and_bounded(c.messages())
    assert c.proc.poll() is None, c.log()


def test_controller_killed_bridge_stops_stream_and_resumes_on_restart(ros_processes):
    domain = 188
    port = free_port()
    controller_params = {'state_input': 'imu', 'loop_mode': 'timer'}
    with MavlinkPeer('udp', port=port) as peer, RosClient(domain) as ros:
        bridge = ros_processes('mavlink_bridge', domain,
                               params={'connection': f'udpin:{LOCALHOST}:{port}', **FAST_LINK})
        controller = start_node('controller', domain, params=controller_params)
        try:
            pub = ros.publisher(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU))
            ros.node.create_timer(TS, lambda: pub.publish(imu_msg(ros)))
            assert ros.spin_until(lambda: len(peer.messages('SET_ATTITUDE_TARGET')) >= 20,
                                  START_TIMEOUT), read_log(bridge) + read_log(controller)
            kill(controller)
            killed = time.monotonic()
            ros.spin_for(1.0)
            limit = SETPOINT_TIMEOUT_S + 2.0 / RATE_HZ + 0.03
            assert not peer.arrivals('SET_ATTITUDE_TARGET', since=killed + limit), \
                read_log(bridge)
            assert bridge.poll() is None, read_log(bridge)
            restarted = time.monotonic()
            controller = start_node('controller', domain, params=controller_params)
            assert ros.spin_until(
                lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=restarted)) >= 20,
                START_TIMEOUT), read_log(bridge) + read_log(controller)
        finally:
            stop(controller)


def test_setpoints_held_back_in_a_stalled_bridge_do_not_restart_the_stream(ros_processes):
    # The bridge is frozen (SIGSTOP) while its setpoint writer still publishes and then
    # stops; on SIGCONT the middleware hands over samples written before the stop. Aged from
    # their writing they are stale; aged from the callback they would restart the stream.
    # (Most likely, Fast DDS waiting ~1 s on a dead peer's shared-memory port does the
    # same without any freeze.)
    domain = 211
    port = free_port()
    with MavlinkPeer('udp', port=port) as peer, RosClient(domain) as ros:
        bridge = ros_processes('mavlink_bridge', domain,
                               params={'connection': f'udpin:{LOCALHOST}:{port}', **FAST_LINK})
        diagnostics = bridge_diagnostics(ros)
        source = SetpointSource(ros)
        assert ros.spin_until(lambda: len(peer.messages('SET_ATTITUDE_TARGET')) >= 20,
                              START_TIMEOUT), read_log(bridge)
        os.killpg(bridge.pid, signal.SIGSTOP)
        try:
            ros.spin_for(0.3)  # ~30 setpoints each way, queued for the frozen reader
            source.enabled = False
            ros.spin_for(0.5)  # every queued setpoint is now older than the timeout
        finally:
            os.killpg(bridge.pid, signal.SIGCONT)
        resumed = time.monotonic()
        ros.spin_for(1.5)
        # the peer reads on, so what the bridge sent before the freeze arrived long before
        assert not peer.arrivals('SET_ATTITUDE_TARGET', since=resumed), read_log(bridge)
        assert ros.spin_until(lambda: any(int(d.get('setpoints_stale_on_arrival', 0)) > 0
                                          for d in diagnostics), 3.0), diagnostics[-1:]
        assert diagnostics[-1]['streaming'] == 'False', diagnostics[-1]
        assert bridge.poll() is None, read_log(bridge)
        source.enabled = True  # fresh setpoints stream again
        restarted = time.monotonic()
        assert ros.spin_until(
            lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=restarted)) >= 10,
            START_TIMEOUT), read_log(bridge)


# ----- MAVLink input ------------------------------------------------------------------------


def test_one_mebibyte_of_garbage_then_valid_frames_processed(ros_processes):
    domain, rng = 190, np.random.default_rng(190)
    port = free_port()
    with MavlinkPeer('udp', port=port) as peer, RosClient(domain) as ros:
        bridge = ros_processes('mavlink_bridge', domain, params={
            'connection': f'udpin:{LOCALHOST}:{port}', **FAST_LINK, 'heartbeat_timeout': 5.0})
        imu = ros.collect(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU),
                          with_time=True)
        diagnostics = bridge_diagnostics(ros)
        SetpointSource(ros)
        assert ros.spin_until(lambda: len(peer.messages('SET_ATTITUDE_TARGET')) >= 5,
                              START_TIMEOUT), read_log(bridge)
        bad_pose, good_pose = ned_q(0.7, 0.0, 0.0), ned_q(-0.3, 0.2, 1.0)
        encoder = peer.encoder(peer.system, peer.component)
        garbage, rounds = 0, 0
        while garbage < 2 ** 20:  # random bytes, truncated and bad-CRC frames, 1 MiB in all
            chunk = rng.integers(0, 256, size=int(rng.integers(1, 2048)), dtype=np.uint8)
            frame = bytearray(peer.attitude_quaternion(bad_pose).pack(encoder))
            truncated = bytes(frame[:int(rng.integers(1, len(frame) - 1))])
            frame[int(rng.integers(10, len(frame)))] ^= 0x5A  # payload or CRC: bad CRC
            for data in (chunk.tobytes(), truncated, bytes(frame), b'\xfd\xff' + bytes(20)):
                peer.send_raw(data)
                garbage += len(data)
            rounds += 1
            if rounds % 32 == 0:
                ros.spin_for(0.01)  # pace it a little: ~1 MiB/s, not a socket overflow
        after = time.monotonic()
        peer.set_attitude(good_pose)
        assert ros.spin_until(lambda: shows_pose(imu, good_pose, after), 5.0), read_log(bridge)
        assert ros.spin_until(
            lambda: len(peer.arrivals('SET_ATTITUDE_TARGET', since=after)) > 20, 3.0)
        assert bridge.poll() is None, read_log(bridge)
        assert not shows_pose(imu, bad_pose), 'a corrupted frame reached autopilot/imu'
        assert ros.spin_until(lambda: diagnostics and int(diagnostics[-1]['parse_errors']) > 0,
                              3.0)


# ----- flood ---------------------------------------------------------------------------------


def newest_sent_age(sent_ns, at_s: float) -> float:
    """Return how old (s) the newest state sent by ``at_s`` was then (inf if none was)."""
    newest = bisect.bisect_right(sent_ns, at_s * 1e9) - 1
    return at_s - sent_ns[newest] * 1e-9 if newest >= 0 else math.inf


def node_stall(command_times, at_s: float) -> float:
    """
    Return how late (s) the controller's loop ran by ``at_s``, from its commands' source times.

    The longer of the last tick interval up to ``at_s`` and the time since that tick, less
    ts. After a stall of the node the overdue tick runs before the states queued meanwhile
    are taken (rclpy runs timers first), so it answers the state from before the stall:
    correct, and as old as the stall was long.
    """
    last = bisect.bisect_right(command_times, at_s) - 1
    if last < 0:
        return 0.0
    interval = command_times[last] - command_times[last - 1] if last >= 1 else 0.0
    return max(0.0, interval - TS, at_s - command_times[last] - TS)


def assert_answers_newest_state(window, sent_ns, command_times):
    """
    Check that each command answered a state at most 2 ts older than the newest one sent.

    ``window`` holds (DDS source time in s, command) in publication order, ``sent_ns`` the
    stamps of every state sent, in order (a stamp is when the state was built, just before it
    was published), ``command_times`` the source times of every command. Stamps never go
    back (no queued older state is answered after a newer one; how evenly they advance, the
    cadence, is an flmpc-bench soak budget). A
    command's state is never more than 2 ts older than the newest state sent when the command
    went out, less any stall of the node itself that its command times show: a pause of the
    flood (this test's process stalled) is not counted against the controller, and timer
    mode may answer a state twice when nothing newer arrived in time. A safe (zero) torque is
    sent only where the flood or the node paused for about the state timeout.
    """
    stamps = [stamp_ns(m.header.stamp) for _, m in window]
    steps = np.diff(stamps) * 1e-9
    assert np.all(steps >= 0.0), steps  # never an older state after a newer one
    lag = [published_s - stamp * 1e-9 - newest_sent_age(sent_ns, published_s)
           - node_stall(command_times, published_s)
           for (published_s, _), stamp in zip(window, stamps)]
    worst = int(np.argmax(lag))
    assert lag[worst] < 2.0 * TS, (
        f'command {worst} of {len(lag)} answered a state {lag[worst]:.4f} s older than the '
        f'newest one sent; {sum(x >= TS for x in lag)} lagged by ts or more')
    unexplained = [t for t, m in window if is_safe(m) and newest_sent_age(sent_ns, t)
                   + node_stall(command_times, t) < STATE_TIMEOUT - TS]
    assert not unexplained, unexplained


def assert_state_ages_follow_the_flood(c, since_s, until_s, sent_ns, command_times):
    """
    Check that the controller's state was never more than 2 ts older than the newest one sent.

    Each diagnostics report published in [since_s, until_s] (DDS source times, s) gives the
    age of the state the controller held then. No state can be younger than the newest one
    sent before the report, so that one's age is subtracted, and so is any stall of the node
    (``node_stall``): a pause of the flood (this test's process stalled) or of the node's
    loop is not counted against the controller.
    """
    excess = [float(values['state_age_s']) - newest_sent_age(sent_ns, published_s)
              - node_stall(command_times, published_s)
              for published_s, report in c.published_reports
              if since_s <= published_s <= until_s and sent_ns[0] * 1e-9 <= published_s
              for values in controller_values([report])]
    assert len(excess) >= 10 and max(excess) < 2.0 * TS, (excess, c.log())


@pytest.mark.serial  # its timing bound assumes no other worker on the cores
def test_state_flood_5khz_keeps_cadence_memory_and_latest_state(
        ros_processes, ros_client_factory):
    c = Controller(ros_processes, ros_client_factory, 189)
    pub = c.state_publisher()
    c.setpoint((0.2, 0.0, 0.0))
    timer = stream_states(c, pub, lambda: imu_msg(c.ros))
    c.wait_values(lambda v: int(v['steps']) > 50, START_TIMEOUT)
    c.ros.node.destroy_timer(timer)
    rate_hz, seconds = 5000.0, 3.0
    start = time.monotonic()
    sent_ns = []  # the flood's stamps, in order (a stamp is the clock when it was built)
    while True:
        now = time.monotonic()
        if now - start >= seconds:
            break
        while len(sent_ns) < int((now - start) * rate_hz):
            msg = imu_msg(c.ros, rates_flu=(0.01, 0.0, 0.0))
            sent_ns.append(stamp_ns(msg.header.stamp))
            pub.publish(msg)
        c.ros.executor.spin_once(timeout_sec=0.0)
    end = time.monotonic()
    published = len(sent_ns)
    final = imu_msg(c.ros, rates_flu=(0.123, -0.045, 0.067))
    pub.publish(final)
    final_ns = stamp_ns(final.header.stamp)
    # the newest state is answered (not one left queued from the flood); waiting for it, not
    # a fixed 50 ms, so a node slow to drain its DDS backlog after the flood is not failed
    assert c.ros.spin_until(lambda: any(stamp_ns(m.header.stamp) == final_ns
                                        for m in c.messages(since=end)), 2.0), c.log()
    assert c.proc.poll() is None, c.log()
    assert published >= 10 * seconds / TS, published  # a flood: >= 10 states per period
    # window and cadence by the command stamps (the answered states' stamps): the test's own
    # receipt times bunch up while it publishes at 5 kHz, the controller's stamps do not
    offset = time.time() - time.monotonic()
    window = [(t, m) for t, m in c.published
              if start + 0.5 <= stamp_ns(m.header.stamp) * 1e-9 - offset < end - 0.5]
    # cadence and RSS growth under load are flmpc-bench soak budgets (bench/budgets.py)
    assert window, c.log()
    command_times = sorted(t for t, _ in c.published)
    assert_answers_newest_state(window, sent_ns, command_times)
    assert_state_ages_follow_the_flood(c, start + offset, end + offset, sent_ns, command_times)
    assert_finite_and_bounded(c.messages())
