"""
The autopilot-facing loop through ROS and MAVLink, and the autopilot peer it flies.

- The peer itself (``support.autopilot_peer.AutopilotPeer`` in a thread, a pymavlink
  client playing the bridge, no ROS): it honours MESSAGE_INTERVAL, answers TIMESYNC,
  applies its link latency and loss, and refuses OFFBOARD without a setpoint stream as
  PX4 does. Functional checks with generous margins, not performance assertions.
- The loop: the sitl wiring (controller + mavlink_bridge processes, ROS_DOMAIN_ID 63,
  LOCALHOST) against the peer in its own process over UDP as PX4, 50 ms one-way
  latency (+-10 ms jitter), a first-order rate loop of tau = 30 ms: 10 runs from level
  to case 2's setpoint must all end within 0.02 rad of it, no sample more than 1 % over
  the rate bound (the acceptance of issue 14).
"""

import math
import os
from pathlib import Path
import socket
import time

from flmpc_ros.bench.sitl import CASE2_SETPOINT, Cell, SitlSession
from flmpc_ros.core.config import config_dir, read_parameter_file
import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
import pytest
from support.autopilot_peer import AutopilotPeer, PX4_MODES

pytestmark = pytest.mark.integration

LOCALHOST = '127.0.0.1'
PEER_SCRIPT = Path(__file__).resolve().parent / 'support' / 'autopilot_peer.py'
LOOP_DOMAIN = 63
RUNS = 10
FLIGHT_S = 3.5
FINAL_BAND_RAD = 0.02
RATE_TOLERANCE = 0.01


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOCALHOST, 0))
        return probe.getsockname()[1]


class Bridge:
    """A pymavlink client in the bridge's place; it keeps every message with its arrival."""

    def __init__(self, connection: str):
        os.environ['MAVLINK20'] = '1'  # mavutil picks the wire protocol when it connects
        self.conn = mavutil.mavlink_connection(connection, source_system=1,
                                               source_component=191, dialect='common')
        self.received = []

    def spin(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            if msg is not None:
                self.received.append((time.monotonic(), msg))

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.spin(0.02)
        return predicate()

    def of(self, kind: str, since: float = -math.inf) -> list:
        return [(t, m) for t, m in self.received if t >= since and m.get_type() == kind]

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def command(self, command: int, *params) -> None:
        values = list(params) + [0.0] * (7 - len(params))
        self.send(self.conn.mav.command_long_encode(1, 1, command, 0, *values))

    def ack(self, command: int, since: float):
        acks = [m for _, m in self.of('COMMAND_ACK', since) if m.command == command]
        return acks[-1].result if acks else None

    def close(self) -> None:
        self.conn.close()


def _udp_pair(**peer_options):
    port = free_udp_port()
    bridge = Bridge(f'udpin:{LOCALHOST}:{port}')
    peer = AutopilotPeer(transport='udp', port=port, **peer_options)
    return peer, bridge


def _rate(arrivals, start, end) -> float:
    inside = [t for t in arrivals if start <= t <= end]
    return (len(inside) - 1) / (inside[-1] - inside[0]) if len(inside) > 2 else 0.0


# ----- the peer -----------------------------------------------------------------------------

def test_peer_honours_message_interval_and_answers_timesync():
    peer, bridge = _udp_pair(autopilot='px4', telemetry_hz=100.0)
    with peer:
        try:
            assert bridge.spin_until(lambda: bridge.of('HEARTBEAT'), 5.0)
            beat = bridge.of('HEARTBEAT')[-1][1]
            assert (beat.type, beat.autopilot) == (mavlink.MAV_TYPE_QUADROTOR,
                                                   mavlink.MAV_AUTOPILOT_PX4)
            assert beat.custom_mode == PX4_MODES['POSCTL']
            assert beat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            asked = time.monotonic()
            bridge.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 31, 1e6 / 20.0)  # 20 Hz
            bridge.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 105, -1)        # off
            assert bridge.spin_until(
                lambda: bridge.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, asked) is not None, 2.0)
            assert all(m.result == mavlink.MAV_RESULT_ACCEPTED
                       for _, m in bridge.of('COMMAND_ACK', asked))
            bridge.spin(0.5)
            window = time.monotonic()
            bridge.spin(2.0)
            quaternion = [t for t, _ in bridge.of('ATTITUDE_QUATERNION', window)]
            assert 12.0 <= _rate(quaternion, window, time.monotonic()) <= 28.0
            assert not bridge.of('HIGHRES_IMU', window)
            assert 50.0 <= _rate([t for t, _ in bridge.of('ATTITUDE', window)], window,
                                 time.monotonic()) <= 130.0  # untouched: its default
            sent = time.monotonic()
            bridge.send(bridge.conn.mav.timesync_encode(0, 123456789))
            assert bridge.spin_until(lambda: [m for _, m in bridge.of('TIMESYNC', sent)
                                              if m.ts1 == 123456789], 2.0)
            answer = [m for _, m in bridge.of('TIMESYNC', sent) if m.ts1 == 123456789][0]
            assert answer.tc1 > 0  # the peer's clock, ns
            # PX4 also asks: its own requests carry tc1 = 0
            assert any(m.tc1 == 0 for _, m in bridge.of('TIMESYNC'))
        finally:
            bridge.close()


def _round_trips(bridge, count: int, period: float) -> list:
    """Send ``count`` TIMESYNC requests; return the round trip of each one answered (s)."""
    sent = {}
    for k in range(count):
        ts1 = 1000 + k
        sent[ts1] = time.monotonic()
        bridge.send(bridge.conn.mav.timesync_encode(0, ts1))
        bridge.spin(period)
    bridge.spin(0.5)
    return [t - sent[m.ts1] for t, m in bridge.of('TIMESYNC') if m.ts1 in sent and m.tc1]


def test_peer_applies_its_latency_in_both_directions():
    peer, bridge = _udp_pair(latency_s=0.1, jitter_s=0.01, telemetry_hz=25.0)
    with peer:
        try:
            assert bridge.spin_until(lambda: bridge.of('HEARTBEAT'), 5.0)
            round_trips = _round_trips(bridge, 10, 0.05)
            assert len(round_trips) == 10
            # 2 x (100 +- 10 ms); generous upper margin for a loaded machine
            assert 0.18 <= min(round_trips) and float(np.median(round_trips)) <= 0.4
            # downlink alone: a telemetry message arrives >= 90 ms after the peer made it
            sent = peer.send_times('ATTITUDE')
            arrivals = [t for t, _ in bridge.of('ATTITUDE')]
            assert arrivals and arrivals[0] - sent[0] >= 0.09
        finally:
            bridge.close()


def test_peer_drops_about_five_percent_with_loss_on():
    peer, bridge = _udp_pair(loss=0.05, telemetry_hz=250.0, seed=3)
    with peer:
        try:
            assert bridge.spin_until(lambda: bridge.of('HEARTBEAT'), 5.0)
            streams = ('ATTITUDE_QUATERNION', 'ATTITUDE', 'HIGHRES_IMU')

            def made():
                return sum(len(peer.send_times(name)) for name in streams)
            # enough samples for a 5 % rate to show (this process also runs the client, so
            # the peer does not always make 3 x 250 Hz)
            assert bridge.spin_until(lambda: made() >= 900, 20.0)
            # no latency: what the peer has made by now has arrived, or is lost
            sent, arrived = made(), sum(len(bridge.of(name)) for name in streams)
            assert 0.02 <= 1.0 - arrived / sent <= 0.08  # downlink: ~5 %
            answered = len(_round_trips(bridge, 300, 0.003))
            assert 0.84 <= answered / 300 <= 0.96  # up and down: 1 - 0.95^2 = 9.75 % lost
        finally:
            bridge.close()


def _setpoint(bridge, type_mask=0, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)):
    bridge.send(bridge.conn.mav.set_attitude_target_encode(0, 1, 1, type_mask, list(q),
                                                           *rates, 0.5))


def test_px4_peer_refuses_offboard_without_the_stream_and_leaves_it_when_it_stops():
    peer, bridge = _udp_pair(autopilot='px4', engage='command', offboard_loss_s=0.5)
    offboard = (1, 6, 0)  # custom mode enabled, PX4 main mode OFFBOARD
    with peer:
        try:
            assert bridge.spin_until(lambda: bridge.of('HEARTBEAT'), 5.0)
            asked = time.monotonic()
            bridge.command(mavlink.MAV_CMD_DO_SET_MODE, *offboard)
            assert bridge.spin_until(
                lambda: bridge.ack(mavlink.MAV_CMD_DO_SET_MODE, asked) is not None, 2.0)
            assert bridge.ack(mavlink.MAV_CMD_DO_SET_MODE, asked) == \
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert peer.mode == 'POSCTL'
            rolled = (math.cos(0.15), math.sin(0.15), 0.0, 0.0)  # 0.3 rad of roll
            for _ in range(30):  # 1.5 s of stream at 20 Hz, not flown before OFFBOARD
                _setpoint(bridge, q=rolled)
                bridge.spin(0.05)
            assert peer.counts['ignored_not_offboard'] >= 20
            assert abs(peer.state()[0]) < 1e-6
            asked = time.monotonic()
            bridge.command(mavlink.MAV_CMD_DO_SET_MODE, *offboard)
            for _ in range(20):  # the stream goes on: 1 s, and the roll is flown
                _setpoint(bridge, q=rolled)
                bridge.spin(0.05)
            assert bridge.ack(mavlink.MAV_CMD_DO_SET_MODE, asked) == mavlink.MAV_RESULT_ACCEPTED
            assert bridge.of('HEARTBEAT')[-1][1].custom_mode == PX4_MODES['OFFBOARD']
            assert peer.state()[0] > 0.2
            bridge.spin(1.5)  # no setpoint for longer than COM_OF_LOSS_T
            assert peer.mode == 'POSCTL' and peer.counts['failsafes'] == 1
            assert bridge.of('HEARTBEAT')[-1][1].custom_mode == PX4_MODES['POSCTL']
        finally:
            bridge.close()


def test_ardupilot_peer_over_tcp_takes_only_the_masks_copter_takes():
    peer = AutopilotPeer(autopilot='ardupilot', transport='tcp', port=0, guided_timeout_s=0.5)
    with peer:
        bridge = Bridge(f'tcp:{LOCALHOST}:{peer.port}')
        try:
            assert bridge.spin_until(lambda: bridge.of('HEARTBEAT'), 5.0)
            beat = bridge.of('HEARTBEAT')[-1][1]
            assert beat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            assert peer.tcp_nodelay()  # set on the accepted socket, as both autopilots do
            assert bridge.spin_until(lambda: peer.mode == 'GUIDED_NOGPS', 2.0)
            refused = ((mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE, (1.0, 0, 0, 0)),
                       (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE, (1.0, 0, 0, 0)),
                       (0, (0.9, 0.0, 0.0, 0.0)))  # not of unit length
            for mask, q in refused:
                _setpoint(bridge, mask, q)
            bridge.spin(0.3)
            assert peer.counts['rejected'] == 3 and peer.counts['accepted'] == 0
            _setpoint(bridge, mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                      rates=(0.5, 0.0, 0.0))  # rates alone: the rate setpoint
            bridge.spin(0.3)
            assert peer.counts['accepted'] == 1 and peer.state()[3] > 0.4
            bridge.spin(1.0)  # GUID_TIMEOUT without a new setpoint: level, staying GUIDED
            assert peer.counts['failsafes'] == 1 and peer.mode == 'GUIDED_NOGPS'
            assert peer.flying['source'] == 'autopilot' and peer.flying['rates_frd'] == (0, 0, 0)
        finally:
            bridge.close()


# ----- the loop through ROS and MAVLink -----------------------------------------------------

@pytest.mark.parametrize('controller', ['flmpc_rate'])
def test_ten_of_ten_runs_converge_through_ros_and_mavlink(controller):
    rate_max = np.asarray(read_parameter_file(config_dir() / 'flmpc.yaml')['rate_max'], float)
    cell = Cell('tau30', 50.0, 50.0, 'udp')  # PX4 over UDP, first order tau 30 ms, 50 ms
    # rates alone: the plant flmpc_rate models (the peer then runs no attitude law)
    session = SitlSession(controller, cell, LOOP_DOMAIN, PEER_SCRIPT, mask_mode='rates')
    outcomes = []
    try:
        for run in range(RUNS):
            flight = session.fly([(CASE2_SETPOINT, FLIGHT_S)], seed=run)
            t_step = flight['phases'][0][0]
            after = flight['t'] >= t_step
            state = flight['state'][after]
            assert flight['peer']['counts']['accepted'] > 20  # flown through the bridge
            error = state[-1, 0:3] - np.asarray(CASE2_SETPOINT)
            error[2] = (error[2] + math.pi) % (2.0 * math.pi) - math.pi
            over = np.count_nonzero(np.any(
                np.abs(state[:, 3:6]) > rate_max * (1.0 + RATE_TOLERANCE), axis=1))
            outcomes.append((run, float(np.max(np.abs(error))), int(over)))
    finally:
        session.close()
    failed = [o for o in outcomes if o[1] > FINAL_BAND_RAD or o[2]]
    assert not failed, f'(run, final error rad, samples over the rate bound): {outcomes}'
