"""
The one stream rule of both bridges, cause by cause, over real DDS and real sockets.

A bridge sends its offboard heartbeat and setpoints (px4_dds_bridge: OffboardControlMode
and VehicleTorqueSetpoint; mavlink_bridge: SET_ATTITUDE_TARGET) only while it has a
fresh vehicle state from the autopilot, the controller's ``controller/status`` says it
controls on a fresh state, and the setpoints are fresh. This test plays the controller
(``FakeController``: status and setpoints, each switchable) against the real bridge
process and the autopilot stand-ins: the PX4 DDS peer (support/px4_dds_peer.py, run with
PX4 v1.16's and v1.17's topic names and ``px4_version`` auto) and the MAVLink peer
(support/mavlink_peer.py). For each cause: the stream stops within the timeout plus one
stream period, stays stopped while the cause holds, and resumes once it clears.
"""

import json
from pathlib import Path
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import controller_status, processes, topics, wiring
from flmpc_ros.ros.controller_status import ControllerStatus
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
import pytest
from support.mavlink_peer import MavlinkPeer
from support.ros_helpers import read_log, ros_processes_fixture, RosClient  # noqa: F401
from test_mavlink_bridge import free_port

px4_msgs = pytest.importorskip('px4_msgs.msg')

pytestmark = pytest.mark.integration

PEER = Path(__file__).parent / 'support' / 'px4_dds_peer.py'
START_TIMEOUT_S = 60.0
PX4_DEFAULTS = read_parameter_file(config_dir() / 'px4_dds_bridge.yaml')
PX4_PERIOD_S = 1.0 / PX4_DEFAULTS['stream_rate_hz']
SETPOINT_TIMEOUT_S = PX4_DEFAULTS['setpoint_timeout']
STATE_TIMEOUT_S = PX4_DEFAULTS['state_timeout']
CONTROLLING = ControllerStatus(True, False, 0.005, True, False)
WATCHDOG = ControllerStatus(False, True, 0.3, True, False)   # its zero torque: not a setpoint
HOLD_S = 1.0        # how long each cause is held
SYSTEM_TO_MONOTONIC_S = time.time() - time.monotonic()  # a DDS source timestamp, monotonic


class FakeController:
    """The controller's outputs as the bridges see them: status at 20 Hz, setpoints at 100 Hz."""

    def __init__(self, ros: RosClient):
        self.ros = ros
        self.status = CONTROLLING
        self.status_on = self.setpoints_on = True
        self.setpoint_times = []
        self.status_pub = ros.publisher(topics.CONTROLLER_STATUS, DiagnosticStatus,
                                        topics.qos(topics.CONTROLLER_STATUS))
        self.torque_pub = ros.publisher(topics.TORQUE_COMMAND, WrenchStamped,
                                        topics.qos(topics.TORQUE_COMMAND))
        self.attitude_pub = ros.publisher(topics.ATTITUDE_TARGET, QuaternionStamped,
                                          topics.qos(topics.ATTITUDE_TARGET))
        self.rate_pub = ros.publisher(topics.RATE_TARGET, Vector3Stamped,
                                      topics.qos(topics.RATE_TARGET))
        ros.node.create_timer(topics.CONTROLLER_STATUS_PERIOD_S, self._publish_status)
        ros.node.create_timer(0.01, self._publish_setpoints)

    def _publish_status(self):
        if self.status_on:
            self.status_pub.publish(controller_status.to_message(self.status, DiagnosticStatus,
                                                                 KeyValue))

    def _publish_setpoints(self):
        if not self.setpoints_on:
            return
        stamp = self.ros.node.get_clock().now().to_msg()
        torque = WrenchStamped()
        torque.header.stamp = stamp
        attitude = QuaternionStamped()
        attitude.header.stamp = stamp
        attitude.quaternion.w = 1.0
        rates = Vector3Stamped()
        rates.header.stamp = stamp
        for publisher, msg in ((self.torque_pub, torque), (self.attitude_pub, attitude),
                               (self.rate_pub, rates)):
            publisher.publish(msg)
        self.setpoint_times.append(time.monotonic())


def after(times, since):
    return [t for t in times if t > since]


def check_cause(ros, stream_times, begin, end, bound_s, label, cleared_by=None):
    """
    Hold a cause, check the stream stops in time and stays off, clear it, see it resume.

    ``begin()`` starts the cause and returns when; ``end()`` (or ``cleared_by()``) clears
    it and returns when. Returns (stopped after, resumed after) in seconds.
    """
    assert ros.spin_until(lambda: len(after(stream_times, time.monotonic() - 0.2)) >= 3,
                          START_TIMEOUT_S), f'{label}: not streaming before the cause'
    started = begin()
    ros.spin_for(HOLD_S)
    sent = after(stream_times, started)
    last = max(sent) if sent else started
    stopped_after = last - started
    cleared = end()
    if cleared_by is not None:
        cleared = cleared_by()
    resumed = ros.spin_until(lambda: bool(after(stream_times, cleared)), 10.0)
    resumed_after = (min(after(stream_times, cleared)) - cleared) if resumed else None
    print(f'{label}: stream stopped {stopped_after:.3f} s after the cause '
          f'(bound {bound_s:.3f} s), resumed {resumed_after} s after it cleared')
    assert stopped_after <= bound_s, (label, stopped_after, bound_s)
    # nothing in the second half of the hold: stopped, not merely slowed
    assert not [t for t in sent if t > started + bound_s + 0.05], label
    assert resumed, f'{label}: the stream did not resume once the cause cleared'
    return stopped_after, resumed_after


# ----- px4_dds_bridge against the PX4 DDS stand-in -----------------------------------------


def start_px4(domain_id, tmp_path: Path, release: str, *peer_options, managed=False):
    peer = processes.start_process(
        [sys.executable, str(PEER), '--px4-version', release, '--record',
         str(tmp_path / 'peer.npz'), *peer_options], domain_id)
    spec = wiring.px4_dds(px4_version='auto', managed=managed)[1]
    lib = Path(processes.installed_executable('px4_dds_bridge')).parent
    (line,) = wiring.command_lines((spec,), lib, tmp_path).values()
    return {'peer': peer, 'bridge': processes.start_process(line, domain_id)}


def px4_report(ros: RosClient, timeout: float, predicate):
    found = []

    def take(msg):
        for status in msg.status:
            if status.name.startswith('px4_dds_bridge'):
                values = {kv.key: kv.value for kv in status.values}
                if predicate(values):
                    found.append(values)

    sub = ros.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, take, 10)
    ros.spin_until(lambda: bool(found), timeout)
    ros.node.destroy_subscription(sub)
    return found[-1] if found else None


def logs(procs) -> str:
    return ''.join(f'\n--- {name}\n{read_log(proc)[-3000:]}' for name, proc in procs.items())


def test_px4_dds_bridge_stops_for_each_cause_and_resumes(tmp_path):
    """PX4 v1.16's names (auto); the peer's estimator stops for 2 s once streaming."""
    domain_id = 95
    procs = start_px4(domain_id, tmp_path, '1.16', '--state-gap', '3.0', str(2 * HOLD_S))
    try:
        with RosClient(domain_id) as ros:
            # when the bridge and the peer published (DDS source timestamps), not when this
            # process got round to a message: a delivery held up here under load once read
            # as a 1.3 s late stop
            stream_times = _Times(ros.collect_publish_times(
                topics.px4_topic(topics.PX4_OFFBOARD_CONTROL_MODE), px4_msgs.OffboardControlMode,
                topics.px4_peer_qos(topics.PX4_OFFBOARD_CONTROL_MODE)), SYSTEM_TO_MONOTONIC_S)
            odometry_times = _Times(ros.collect_publish_times(
                topics.px4_topic(topics.PX4_VEHICLE_ODOMETRY), px4_msgs.VehicleOdometry,
                topics.px4_qos(topics.PX4_VEHICLE_ODOMETRY)), SYSTEM_TO_MONOTONIC_S)
            controller = FakeController(ros)
            report = px4_report(ros, START_TIMEOUT_S, lambda v: v['streaming'] == 'True')
            assert report is not None, logs(procs)
            assert report['px4_version'] == '1.16'

            # 1. state stale: the peer's estimator pauses (2 s) 3 s after the stream began;
            # half a second of silence is that pause, not a hiccup of a loaded machine
            def gap_began():
                assert ros.spin_until(lambda: odometry_times.gap(0.5), 10.0), 'no gap'
                return odometry_times.last()

            def gap_ended():
                assert ros.spin_until(lambda: not odometry_times.gap(0.05), 10.0)
                return odometry_times.last()
            check_cause(ros, stream_times, gap_began, lambda: None,
                        STATE_TIMEOUT_S + PX4_PERIOD_S, 'state stale', gap_ended)

            # 2. setpoints stale: the controller's outputs stop, its status goes on
            def stop_setpoints():
                controller.setpoints_on = False
                return controller.setpoint_times[-1]

            def resume_setpoints():
                controller.setpoints_on = True
                return time.monotonic()
            check_cause(ros, stream_times, stop_setpoints, resume_setpoints,
                        SETPOINT_TIMEOUT_S + PX4_PERIOD_S, 'setpoints stale')

            # 3. the controller says its outputs are the watchdog's
            def say_stale():
                controller.status = WATCHDOG
                return time.monotonic()

            def say_controlling():
                controller.status = CONTROLLING
                return time.monotonic()
            check_cause(ros, stream_times, say_stale, say_controlling,
                        SETPOINT_TIMEOUT_S + PX4_PERIOD_S, 'controller says stale')

            # 4. the controller's status stops (a dead or hung controller), outputs go on
            def silence():
                controller.status_on = False
                return time.monotonic()

            def speak():
                controller.status_on = True
                return time.monotonic()
            check_cause(ros, stream_times, silence, speak,
                        SETPOINT_TIMEOUT_S + PX4_PERIOD_S, 'controller status stale')

            report = px4_report(ros, 5.0, lambda v: True)
            for cause in ('state_stale', 'setpoints_stale', 'controller_stale'):
                assert int(report[f'not_streamed.{cause}']) > 0, (cause, report)
    finally:
        processes.stop_processes(list(procs.values()))
    counts = json.loads(read_log(procs['peer']).strip().splitlines()[-1])['counts']
    assert counts['bad_torque_setpoints'] == 0


def test_px4_dds_bridge_never_streams_without_a_state(tmp_path):
    """PX4 v1.17's names (auto), vehicle_status only: no stream, whatever the controller says."""
    domain_id = 96
    procs = start_px4(domain_id, tmp_path, '1.17', '--odometry-hz', '0', '--attitude-hz', '0',
                      '--sensor-hz', '0')
    try:
        with RosClient(domain_id) as ros:
            mode_times = ros.collect(
                topics.px4_topic(topics.PX4_OFFBOARD_CONTROL_MODE), px4_msgs.OffboardControlMode,
                topics.px4_peer_qos(topics.PX4_OFFBOARD_CONTROL_MODE))
            torques = ros.collect(topics.px4_topic(topics.PX4_TORQUE_SETPOINT),
                                  px4_msgs.VehicleTorqueSetpoint,
                                  topics.px4_peer_qos(topics.PX4_TORQUE_SETPOINT))
            FakeController(ros)
            report = px4_report(ros, START_TIMEOUT_S,
                                lambda v: int(v['not_streamed.no_state']) > 100)
            assert report is not None, logs(procs)
            assert report['px4_version'] == '1.17'
            assert report['streaming'] == 'False'
            assert report['not_streaming_reason'] == 'no vehicle state from the autopilot'
            assert not mode_times and not torques
    finally:
        processes.stop_processes(list(procs.values()))


def test_px4_dds_bridge_managed_sends_nothing_unless_active(tmp_path):
    """managed: nothing to PX4 while unconfigured or inactive; the stream while active."""
    domain_id = 99
    procs = start_px4(domain_id, tmp_path, '1.15', managed=True)
    try:
        with RosClient(domain_id) as ros:
            mode_times = _Times(ros.collect(
                topics.px4_topic(topics.PX4_OFFBOARD_CONTROL_MODE), px4_msgs.OffboardControlMode,
                topics.px4_peer_qos(topics.PX4_OFFBOARD_CONTROL_MODE), with_time=True))
            FakeController(ros)
            node = '/px4_dds_bridge'
            assert ros.lifecycle_state(node, START_TIMEOUT_S) == 'unconfigured', logs(procs)
            assert ros.change_state(node, 'configure', 30.0)[0], logs(procs)
            ros.spin_for(3.0)
            assert not list(mode_times), 'a heartbeat while inactive'
            assert ros.change_state(node, 'activate', 10.0)[0], logs(procs)
            assert ros.spin_until(lambda: len(list(mode_times)) > 10, 30.0), logs(procs)
            ok, stopped = ros.change_state(node, 'deactivate', 10.0)
            assert ok
            ros.spin_for(1.0)
            assert not after(mode_times, stopped + 2 * PX4_PERIOD_S), 'sent after deactivate'
    finally:
        processes.stop_processes(list(procs.values()))


class _Times:
    """
    The times of a ``collect(..., with_time=True)`` list, on the monotonic clock.

    ``offset_s``: subtracted from each time, for a ``collect_publish_times`` list (system
    clock): ``SYSTEM_TO_MONOTONIC_S``.
    """

    def __init__(self, collected, offset_s: float = 0.0):
        self.collected = collected
        self.offset_s = offset_s

    def __iter__(self):
        return iter(t - self.offset_s for t, _ in self.collected)

    def last(self) -> float:
        return self.collected[-1][0] - self.offset_s if self.collected else -float('inf')

    def gap(self, seconds: float) -> bool:
        """Say whether nothing came for ``seconds`` (after something did)."""
        return bool(self.collected) and time.monotonic() - self.last() > seconds


# ----- mavlink_bridge against the MAVLink peer ----------------------------------------------

MAVLINK_RATE_HZ = 50.0
MAVLINK_TIMEOUT_S = 0.2


def test_mavlink_bridge_stops_for_each_cause_and_resumes(ros_processes):
    domain_id = 97
    port = free_port()
    with MavlinkPeer(transport='udp', port=port, attitude_rate_hz=50.0) as peer:
        proc = ros_processes('mavlink_bridge', domain_id, params={
            'connection': f'udpin:127.0.0.1:{port}', 'rate_hz': MAVLINK_RATE_HZ,
            'setpoint_timeout': MAVLINK_TIMEOUT_S, 'state_timeout': MAVLINK_TIMEOUT_S,
            'heartbeat_timeout': 1.5})
        with RosClient(domain_id) as ros:
            controller = FakeController(ros)

            class Sent:
                def __iter__(self):
                    return iter(peer.arrivals('SET_ATTITUDE_TARGET'))
            stream_times = Sent()
            assert ros.spin_until(lambda: len(list(stream_times)) > 5, START_TIMEOUT_S), \
                read_log(proc)
            bound = MAVLINK_TIMEOUT_S + 1.0 / MAVLINK_RATE_HZ

            def pause_state():
                peer.pause('ATTITUDE_QUATERNION')
                return time.monotonic()

            def resume_state():
                peer.pause('ATTITUDE_QUATERNION', False)
                return time.monotonic()
            # the peer's last state may have left up to one of its periods before the pause
            check_cause(ros, stream_times, pause_state, resume_state, bound + 0.02,
                        'mavlink: state stale')

            def stop_setpoints():
                controller.setpoints_on = False
                return controller.setpoint_times[-1]

            def resume_setpoints():
                controller.setpoints_on = True
                return time.monotonic()
            check_cause(ros, stream_times, stop_setpoints, resume_setpoints, bound,
                        'mavlink: setpoints stale')

            def say_stale():
                controller.status = WATCHDOG
                return time.monotonic()

            def say_controlling():
                controller.status = CONTROLLING
                return time.monotonic()
            check_cause(ros, stream_times, say_stale, say_controlling, bound,
                        'mavlink: controller says stale')

            def silence():
                controller.status_on = False
                return time.monotonic()

            def speak():
                controller.status_on = True
                return time.monotonic()
            check_cause(ros, stream_times, silence, speak, bound, 'mavlink: controller stale')


def test_mavlink_bridge_never_streams_without_a_state(ros_processes):
    domain_id = 98
    port = free_port()
    with MavlinkPeer(transport='udp', port=port, attitude_rate_hz=50.0) as peer:
        peer.pause('ATTITUDE_QUATERNION')
        proc = ros_processes('mavlink_bridge', domain_id, params={
            'connection': f'udpin:127.0.0.1:{port}', 'rate_hz': MAVLINK_RATE_HZ,
            'setpoint_timeout': MAVLINK_TIMEOUT_S, 'state_timeout': MAVLINK_TIMEOUT_S,
            'heartbeat_timeout': 1.5})
        with RosClient(domain_id) as ros:
            FakeController(ros)
            reports = []

            def keep(msg):
                for status in msg.status:
                    if status.name.startswith('mavlink_bridge'):
                        reports.append({kv.key: kv.value for kv in status.values})
            ros.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, keep, 10)
            assert ros.spin_until(
                lambda: reports and int(reports[-1]['not_streamed.no_state']) > 50,
                START_TIMEOUT_S), read_log(proc)
            assert reports[-1]['not_streaming_reason'] == 'no vehicle state from the autopilot'
            assert not peer.arrivals('SET_ATTITUDE_TARGET')
