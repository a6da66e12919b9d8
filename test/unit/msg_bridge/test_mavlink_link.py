"""
Tests of msg_bridge.link without sockets or ROS, and of the bridge's parameter files.

The link runs on a fake pymavlink connection (queued messages in, written bytes
recorded) and a fake clock, so adoption, filtering, stream requests, heartbeat
loss and backoff are checked step by step.
"""

import hashlib
from pathlib import Path
import re
import time

from flmpc_ros.core.config import read_parameter_file, Settings
from msg_bridge import link as link_module
from msg_bridge.link import (
    EchoRoundTrip, is_autopilot_heartbeat, LinkLatencyEstimator, LinkSettings, load_signing_key,
    MavlinkLink, StreamSpec)
import numpy as np
from pymavlink.dialects.v20 import common as mavlink
import pytest

CONFIG_DIR = Path(__file__).resolve().parents[3] / 'config'
KEY = bytes(range(32))


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class FakeConnection:
    """What MavlinkLink uses of a pymavlink mavfile."""

    def __init__(self, source_system, source_component):
        self.written = []
        self.mav = mavlink.MAVLink(self, source_system, source_component)
        self.inbox = []
        self.closed = False
        self.fail_reads = None

    def write(self, data):
        self.written.append(bytes(data))

    def recv_msg(self):
        if self.fail_reads is not None:
            raise self.fail_reads
        return self.inbox.pop(0) if self.inbox else None

    def setup_signing(self, key, sign_outgoing, allow_unsigned_callback):
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = sign_outgoing
        self.mav.signing.allow_unsigned_callback = allow_unsigned_callback

    def close(self):
        self.closed = True

    def sent(self):
        parser = mavlink.MAVLink(None)
        return [m for data in self.written for m in parser.parse_buffer(bytearray(data)) or []]


def _from(system, component, msg):
    """Give ``msg`` the header it would have if ``system/component`` had sent it."""
    data = msg.pack(mavlink.MAVLink(None, system, component))
    return mavlink.MAVLink(None).parse_buffer(bytearray(data))[0]


def _heartbeat(system=1, component=1, mav_type=mavlink.MAV_TYPE_QUADROTOR,
               autopilot=mavlink.MAV_AUTOPILOT_PX4, custom_mode=6 << 16, armed=False):
    mav = mavlink.MAVLink(None)
    base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return _from(system, component, mav.heartbeat_encode(
        mav_type, autopilot, base_mode, custom_mode, 4))


def _attitude(system=1, component=1):
    return _from(system, component, mavlink.MAVLink(None).attitude_quaternion_encode(
        0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _ack(result, system=1, component=1):
    return _from(system, component, mavlink.MAVLink(None).command_ack_encode(
        511, result, 0, 0, 0, 0))


def _make_link(**overrides):
    clock = FakeClock()
    connections = []

    def connect(settings, source_system):
        conn = FakeConnection(source_system, settings.source_component)
        connections.append(conn)
        return conn

    settings = LinkSettings(connection='tcp:127.0.0.1:5760', **overrides)
    link = MavlinkLink(settings, clock=clock, connect=connect)
    link.service()
    return link, clock, connections


# ----- TIMESYNC: the link latency ----------------------------------------------------------

def _timesync(tc1, ts1, system=1, component=1):
    return _from(system, component, mavlink.MAVLink(None).timesync_encode(tc1, ts1))


def test_latency_is_half_the_median_round_trip_of_matched_replies():
    estimator = LinkLatencyEstimator(window=5, max_age_s=5.0)
    assert estimator.one_way_s(0.0) is None
    round_trips = [0.100, 0.104, 0.096, 0.300, 0.102]  # one late answer (a retransmission)
    for k, round_trip in enumerate(round_trips):
        sent = 10.0 + k
        ts1 = estimator.request(sent)
        assert ts1 == round(sent * 1e9)  # the request's own clock, in ns
        assert estimator.reply(ts1, sent + round_trip) == pytest.approx(round_trip)
    # sorted: 0.096 0.100 0.102 0.104 0.300 -> median 0.102, the outlier has no weight
    assert estimator.round_trip_s(15.0) == pytest.approx(0.102)
    assert estimator.one_way_s(15.0) == pytest.approx(0.051)
    assert estimator.reply(123, 15.0) is None  # never sent
    assert estimator.reply(round(10.0 * 1e9), 15.0) is None  # answered already
    assert (estimator.requests, estimator.replies, estimator.unmatched) == (5, 5, 2)
    ts1 = estimator.request(15.0)
    estimator.reply(ts1, 15.2)  # window of 5: the first (0.100) drops out for 0.2
    # sorted: 0.096 0.102 0.104 0.200 0.300
    assert estimator.round_trip_s(15.2) == pytest.approx(0.104)


def test_latency_estimate_expires_and_old_requests_are_forgotten():
    estimator = LinkLatencyEstimator(window=15, max_age_s=2.0)
    ts1 = estimator.request(1.0)
    assert estimator.reply(ts1, 1.04) == pytest.approx(0.04)
    assert estimator.one_way_s(3.0) == pytest.approx(0.02)
    assert estimator.one_way_s(3.1) is None  # no answer for more than max_age_s
    stale = estimator.request(4.0)
    estimator.request(6.5)  # forgets the request of 4.0
    assert estimator.reply(stale, 6.6) is None
    estimator.reset()
    assert estimator.samples == 0 and estimator.one_way_s(6.6) is None


def test_link_sends_timesync_measures_and_answers_the_autopilot():
    link, clock, (conn,) = _make_link(timesync_period_s=0.2)
    link.service()
    assert not [m for m in conn.sent() if m.get_type() == 'TIMESYNC']  # not before ready
    conn.inbox = [_heartbeat()]
    link.poll()
    link.service()
    requests = [m for m in conn.sent() if m.get_type() == 'TIMESYNC']
    assert len(requests) == 1 and requests[0].tc1 == 0
    assert requests[0].ts1 == round(clock.now * 1e9)
    clock.now += 0.1
    link.service()  # within the period: no second request
    assert len([m for m in conn.sent() if m.get_type() == 'TIMESYNC']) == 1
    clock.now += 0.03  # the answer comes 0.13 s after the request
    conn.inbox = [_timesync(555, requests[0].ts1, system=9),  # not the target: filtered
                  _timesync(777, requests[0].ts1)]
    link.poll()
    assert link.latency.one_way_s(clock.now) == pytest.approx(0.065)
    # the autopilot's own request: answered with our clock and its ts1
    conn.inbox = [_timesync(0, 424242)]
    link.poll()
    answer = [m for m in conn.sent() if m.get_type() == 'TIMESYNC'][-1]
    assert answer.ts1 == 424242 and answer.tc1 == round(clock.now * 1e9)
    stats = link.stats()
    assert (stats['timesync_requests'], stats['timesync_replies'],
            stats['timesync_answered']) == (1, 1, 1)
    clock.now += 0.2
    link.service()
    assert len([m for m in conn.sent() if m.get_type() == 'TIMESYNC' and m.tc1 == 0]) == 2


def test_no_timesync_when_off_and_bridge_falls_back():
    from msg_bridge.bridge import link_latency
    link, clock, (conn,) = _make_link()
    conn.inbox = [_heartbeat()]
    link.poll()
    for _ in range(3):
        link.service()
        clock.now += 1.0
    assert not [m for m in conn.sent() if m.get_type() == 'TIMESYNC']
    assert link_latency(link.latency.one_way_s(clock.now), 0.02) == (0.02, 'parameter')
    assert link_latency(0.031, 0.02) == (0.031, 'timesync')
    assert link_latency(float('nan'), 0.02) == (0.02, 'parameter')


# ----- heartbeats and target adoption ------------------------------------------------------

# ----- the stream's round trip from the ATTITUDE_TARGET echo -------------------------------

def _through_float32(values):
    return tuple(float(v) for v in np.asarray(values, dtype=np.float32))


def test_echo_round_trip_times_the_message_it_answers():
    echo = EchoRoundTrip(max_age_s=2.0)
    sent = [(0.1 * k, (0.01 * k, -0.2, 0.3 + 1e-9 * k)) for k in range(10)]  # 10 Hz, all new
    for at, rates in sent:
        echo.sent(rates, at)
    # the autopilot echoes message 6 (sent at 0.6 s) at 0.93 s: through float32 as on the wire
    assert echo.echo(_through_float32(sent[6][1]), 0.93) == pytest.approx(0.33)
    # a re-normalized quaternion still matches (within the tolerance), another does not
    q = np.array([0.9, 0.1, -0.2, 0.3])
    echo.sent(tuple(q), 1.0)
    assert echo.echo(tuple(q / np.linalg.norm(q) * (1 + 2e-6)), 1.05) is None  # not equal
    assert echo.unmatched == 1
    echo.sent(tuple(q / np.linalg.norm(q)), 1.1)
    assert echo.echo(_through_float32(q / np.linalg.norm(q)), 1.15) == pytest.approx(0.05)
    assert echo.matched == 2 and echo.round_trips() == pytest.approx([0.33, 0.05])


def test_echo_of_a_held_setpoint_is_not_timed_and_old_sends_are_forgotten():
    echo = EchoRoundTrip(max_age_s=1.0)
    for k in range(5):                      # the same setpoint, five times
        echo.sent((0.0, 0.0, 0.5), 0.02 * k)
    # which copy is answered cannot be told: timing it from the last would understate
    assert echo.echo((0.0, 0.0, 0.5), 0.12) is None
    assert echo.ambiguous == 1 and echo.matched == 0
    echo.sent((0.1, 0.0, 0.5), 0.2)         # a new value begins a run: timed
    assert echo.echo((0.1, 0.0, 0.5), 0.26) == pytest.approx(0.06)
    # 1 s later the sends are forgotten: an echo of them is unmatched, never a huge round trip
    assert echo.echo((0.1, 0.0, 0.5), 1.5) is None
    assert echo.unmatched == 1
    assert echo.echo((float('nan'),) * 3, 1.6) is None and echo.unmatched == 2


def test_armed_state_from_the_heartbeat():
    link, _, (conn,) = _make_link()
    assert link.armed is None               # nothing heard yet
    conn.inbox = [_heartbeat(armed=False)]
    link.poll()
    assert link.armed is False
    conn.inbox = [_heartbeat(armed=True)]
    link.poll()
    assert link.armed is True and link.flight_mode == 'OFFBOARD'


def test_autopilot_heartbeat_recognised():
    assert is_autopilot_heartbeat(_heartbeat())
    assert is_autopilot_heartbeat(_heartbeat(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA))
    assert not is_autopilot_heartbeat(_heartbeat(mav_type=mavlink.MAV_TYPE_GCS))
    assert not is_autopilot_heartbeat(_heartbeat(mav_type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER))
    assert not is_autopilot_heartbeat(_heartbeat(autopilot=mavlink.MAV_AUTOPILOT_INVALID))


def test_target_adopted_from_first_autopilot_heartbeat_only():
    link, _, (conn,) = _make_link()
    conn.inbox = [_attitude(1, 1),  # before any heartbeat: nobody to accept it from
                  _heartbeat(255, 190, mav_type=mavlink.MAV_TYPE_GCS),
                  _heartbeat(7, 191, mav_type=mavlink.MAV_TYPE_ONBOARD_CONTROLLER),
                  _heartbeat(3, 1), _heartbeat(9, 1), _attitude(3, 1), _attitude(9, 1),
                  _attitude(3, 42)]
    accepted = link.poll()
    assert link.target == (3, 1) and link.ready
    assert [m.get_type() for m in accepted] == ['HEARTBEAT', 'ATTITUDE_QUATERNION']
    assert link.counters['ignored_other_system'] >= 2
    assert link.counters['ignored_other_component'] == 1
    assert conn.mav.srcSystem == 3  # own system id adopted too
    assert link.flight_mode == 'OFFBOARD'


def test_target_and_source_overrides():
    link, _, (conn,) = _make_link(target_system=9, source_system=200)
    conn.inbox = [_heartbeat(3, 1), _heartbeat(9, 1)]
    link.poll()
    assert link.target == (9, 1)
    assert conn.mav.srcSystem == 200


def test_fixed_target_needs_its_heartbeat_before_ready():
    link, _, (conn,) = _make_link(target_system=5, target_component=1)
    assert link.target == (5, 1) and not link.ready
    conn.inbox = [_heartbeat(1, 1)]
    link.poll()
    assert not link.ready
    conn.inbox = [_heartbeat(5, 1)]
    link.poll()
    assert link.ready


def test_nothing_is_sent_before_a_heartbeat():
    link, _, (conn,) = _make_link()
    link.service()
    assert not link.send(mavlink.MAVLink(None).heartbeat_encode(18, 8, 0, 0, 4))
    assert conn.written == []


# ----- own heartbeat and stream requests ---------------------------------------------------

def test_heartbeat_at_1_hz_and_requests_one_at_a_time_until_acked():
    streams = (StreamSpec(31, 'ATTITUDE_QUATERNION', 50.0),
               StreamSpec(105, 'HIGHRES_IMU', 50.0, required=False))
    link, clock, (conn,) = _make_link(streams=streams, ack_timeout=1.0)
    conn.inbox = [_heartbeat()]
    link.poll()
    link.service()
    sent = conn.sent()
    assert [m.get_type() for m in sent] == ['HEARTBEAT', 'COMMAND_LONG']
    assert sent[0].type == 18 and sent[0].autopilot == 8
    assert (sent[1].param1, sent[1].param2, sent[1].confirmation) == (31, 20000.0, 0)
    clock.now += 0.5
    link.service()  # no ack yet, not timed out: nothing new
    assert len(conn.sent()) == 2
    clock.now += 0.6
    link.service()  # retried with the next confirmation number
    assert conn.sent()[-1].confirmation == 1
    conn.inbox = [_ack(mavlink.MAV_RESULT_ACCEPTED), _heartbeat()]
    link.poll()
    assert link.requests[0].state == 'accepted'
    link.service()
    assert conn.sent()[-1].param1 == 105
    conn.inbox = [_ack(mavlink.MAV_RESULT_UNSUPPORTED)]
    link.poll()
    assert link.stats()['stream_requests'] == {
        'ATTITUDE_QUATERNION': 'accepted', 'HIGHRES_IMU': 'unsupported'}
    assert link.last_error == ''  # an optional stream may be refused


def test_required_request_without_ack_gives_up_and_reports():
    link, clock, (conn,) = _make_link(streams=(StreamSpec(31, 'ATTITUDE_QUATERNION', 50.0),),
                                      request_attempts=2, heartbeat_timeout=60.0)
    conn.inbox = [_heartbeat()]
    link.poll()
    for _ in range(4):
        link.service()
        clock.now += 1.1
    assert link.requests[0].state == 'no_ack'
    assert 'no COMMAND_ACK' in link.last_error
    assert sum(m.get_type() == 'COMMAND_LONG' for m in conn.sent()) == 2


def test_ack_for_another_component_is_not_ours():
    link, _, (conn,) = _make_link(streams=(StreamSpec(31, 'ATTITUDE_QUATERNION', 50.0),))
    conn.inbox = [_heartbeat()]
    link.poll()
    link.service()
    other = _from(1, 1, mavlink.MAVLink(None).command_ack_encode(511, 0, 0, 0, 255, 190))
    conn.inbox = [other]
    link.poll()
    assert link.requests[0].state == 'sent'


# ----- link loss and reconnect -------------------------------------------------------------

def test_heartbeat_loss_reconnects_and_readopts():
    link, clock, connections = _make_link(heartbeat_timeout=3.0)
    connections[0].inbox = [_heartbeat(4, 1)]
    link.poll()
    assert link.target == (4, 1)
    clock.now += 3.5
    link.service()
    assert connections[0].closed and not link.connected
    assert link.counters['link_losses'] == 1
    link.service()  # a link that worked is reopened at once
    assert len(connections) == 2 and link.target is None
    connections[1].inbox = [_heartbeat(6, 1)]
    link.poll()
    assert link.target == (6, 1)


def test_socket_error_and_backoff_doubles_to_the_limit():
    clock = FakeClock()
    attempts = []

    def refuse(settings, source_system):
        attempts.append(clock.now)
        raise ConnectionRefusedError('refused')

    settings = LinkSettings(connection='tcp:127.0.0.1:5760', reconnect_min=0.5,
                            reconnect_max=2.0)
    link = MavlinkLink(settings, clock=clock, connect=refuse)
    for _ in range(800):
        link.service()
        clock.now += 0.01
    gaps = [b - a for a, b in zip(attempts, attempts[1:])]
    assert gaps[:4] == pytest.approx([0.5, 1.0, 2.0, 2.0], abs=0.015)
    assert 'refused' in link.last_error and not link.connected


def test_read_error_loses_link_and_parser_errors_are_counted():
    link, _, connections = _make_link()
    connections[0].inbox = [_heartbeat()]
    link.poll()
    connections[0].fail_reads = ValueError('garbage')
    assert link.poll() == []
    assert link.counters['parse_errors'] == 1 and link.connected
    connections[0].fail_reads = ConnectionResetError('reset')
    link.poll()
    assert not link.connected and link.counters['link_losses'] == 1


def test_udp_listener_is_kept_open_on_heartbeat_loss():
    clock = FakeClock()
    connections = []

    def connect(settings, source_system):
        connections.append(FakeConnection(source_system, settings.source_component))
        return connections[-1]

    settings = LinkSettings(connection='udpin:127.0.0.1:14540', heartbeat_timeout=1.0)
    link = MavlinkLink(settings, clock=clock, connect=connect)
    link.service()
    connections[0].inbox = [_heartbeat()]
    link.poll()
    clock.now += 1.5
    link.service()
    assert len(connections) == 1 and link.connected and link.target is None
    assert link.counters['link_losses'] == 1


# ----- signing -----------------------------------------------------------------------------

def test_signing_key_file_formats(tmp_path):
    hex_file = tmp_path / 'hex.key'
    hex_file.write_text(KEY.hex() + '\n')
    raw_file = tmp_path / 'raw.key'
    raw_file.write_bytes(KEY)
    phrase_file = tmp_path / 'phrase.key'
    phrase_file.write_text('correct horse battery staple\n')
    assert load_signing_key(hex_file) == KEY
    assert load_signing_key(raw_file) == KEY
    phrase_key = hashlib.sha256(b'correct horse battery staple').digest()
    assert load_signing_key(phrase_file) == phrase_key
    (tmp_path / 'empty.key').write_text('\n')
    with pytest.raises(ValueError, match='empty'):
        load_signing_key(tmp_path / 'empty.key')
    with pytest.raises(ValueError, match='cannot read'):
        load_signing_key(tmp_path / 'missing.key')


def _signed(msg, key, system=1, component=1, link_id=1, timestamp=None):
    mav = mavlink.MAVLink(None, system, component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp or _signing_now()
    return bytearray(msg.pack(mav))


def _signing_now():
    return int((time.time() - 1420070400) * 100000)


def test_forged_frame_does_not_poison_the_replay_window():
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    parser.signing.secret_key = KEY
    parser.signing.allow_unsigned_callback = lambda mav, msg_id: False
    link_module._keep_timestamps_of_bad_signatures_out(parser)
    heartbeat = mavlink.MAVLink(None).heartbeat_encode(2, 12, 0, 0, 4)
    now = _signing_now()
    forged = _signed(heartbeat, bytes(32), timestamp=now + 10 ** 9)  # wrong key, far future
    genuine = _signed(heartbeat, KEY, timestamp=now)
    results = [m.get_type() for m in parser.parse_buffer(forged + genuine)]
    assert results == ['BAD_DATA', 'HEARTBEAT']
    assert parser.signing.badsig_count == 1 and parser.signing.reject_count == 1


# ----- the bridge's parameter files --------------------------------------------------------

_LINE = re.compile(r'^(?P<indent> *)(?P<key>[^\s:#][^:#]*?):(?:\s+(?P<value>[^#\s][^#]*?))?'
                   r'\s*(?:#\s*(?P<comment>.*))?$')
_INTERVAL = re.compile(r'^(?P<open>[\[(])\s*(?P<low>[^,\])]+?)\s*,\s*(?P<high>[^\])]+?)\s*'
                       r'(?P<close>[\])])')


def _leaf_comments(path):
    leaves = {}
    for raw in path.read_text().splitlines():
        if not raw.strip() or raw.lstrip().startswith('#'):
            continue
        match = _LINE.match(raw)
        assert match, f'{path.name}: cannot parse line {raw!r}'
        if match['value'] is not None:
            leaves[match['key']] = match['comment']
    return leaves


@pytest.mark.parametrize('autopilot, connection', [
    ('px4', 'udpin:127.0.0.1:14540'), ('ardupilot', 'tcp:127.0.0.1:5760')])
def test_bridge_parameter_files(autopilot, connection):
    from msg_bridge.bridge import BRIDGE_SCHEMA, check_bridge_settings
    path = CONFIG_DIR / f'bridge_{autopilot}.yaml'
    values = read_parameter_file(path, 'mavlink_bridge')
    settings = Settings(BRIDGE_SCHEMA, values, check_bridge_settings)
    assert settings['autopilot'] == autopilot and settings['connection'] == connection
    assert settings['source_component'] == 191 and settings['rate_hz'] == 50.0
    comments = _leaf_comments(path)
    assert set(comments) == {spec.name for spec in BRIDGE_SCHEMA}
    for spec in BRIDGE_SCHEMA:
        comment = comments[spec.name]
        assert comment, f'{spec.name}: no comment'
        units, _, rest = comment.partition(',')
        assert units.strip() == spec.units, comment
        if spec.kind in ('int', 'float'):
            interval = _INTERVAL.match(rest.strip())
            assert interval, f'{spec.name}: no range in {comment!r}'
            assert (interval['open'] == '(') == spec.low_open, comment
            assert float(interval['low']) == spec.low and float(interval['high']) == spec.high
        for choice in spec.choices:
            assert re.search(rf'\b{re.escape(choice)}\b', rest), f'{spec.name} lacks {choice}'
