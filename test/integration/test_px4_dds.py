"""
px4_dds_bridge over real DDS against a PX4-like peer (support/px4_dds_peer.py): no PX4.

The closed loop is controller -> px4_dds_bridge -> peer (nonlinear plant from the
normalized torque) -> bridge -> controller, the processes of ``wiring.px4_dds`` rendered
with ``wiring.command_lines``. Its independent reference is the in-process lockstep run
of the same controller (flmpc-reproduce's functions). The 1.10x settling bound is
checked with the peer in lockstep (deterministic); the real-time run is measured and
printed only, as it depends on the machine's speed. Each test uses its own
ROS_DOMAIN_ID (90-94).
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

from diagnostic_msgs.msg import DiagnosticArray
from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import processes, topics, wiring
from flmpc_ros.sim import metrics, reproduce
from flmpc_ros.sim.scenario import load_scenario, resolve_scenario
from geometry_msgs.msg import WrenchStamped
from msg_bridge import px4_topics
import numpy as np
import pytest
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from support.ros_helpers import read_log, RosClient

px4_msgs = pytest.importorskip('px4_msgs.msg')

pytestmark = [pytest.mark.integration, pytest.mark.slow]

PEER = Path(__file__).parent / 'support' / 'px4_dds_peer.py'
AXES = ('roll', 'pitch', 'yaw')
SETTLING_RATIO = 1.10
START_TIMEOUT_S = 60.0
LOCKSTEP_TIMEOUT_S = 300.0


def start_peer(domain_id, record: Path, *options):
    """Start the stock PX4 stand-in: vehicle_odometry, vehicle_attitude, sensor_combined."""
    return processes.start_process(
        [sys.executable, str(PEER), '--record', str(record), *options], domain_id)


def start_specs(specs, domain_id, params_dir: Path) -> dict:
    lib = Path(processes.installed_executable('px4_dds_bridge')).parent
    lines = wiring.command_lines(specs, lib, params_dir)
    return {name: processes.start_process(line, domain_id) for name, line in lines.items()}


def logs(procs) -> str:
    return ''.join(f'\n--- {name}\n{read_log(proc)[-3000:]}' for name, proc in procs.items())


def bridge_report(ros: RosClient, timeout: float, predicate=lambda values: True):
    """Return the px4_dds_bridge diagnostics values once ``predicate`` holds (None: never)."""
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


def call_trigger(ros: RosClient, name: str, timeout: float = 10.0):
    client = ros.node.create_client(Trigger, name)
    assert client.wait_for_service(timeout_sec=timeout), f'no service {name}'
    future = client.call_async(Trigger.Request())
    ros.spin_until(future.done, timeout)
    return future.result()


def lockstep_reference(tmp_path: Path) -> dict:
    """Case 2 of FLMPC in process (the lockstep reference): its metrics."""
    args = reproduce.build_parser().parse_args(
        ['--case', '2', '--controllers', 'flmpc', '--out', str(tmp_path), '--no-plots'])
    settings, quad, plan = reproduce.prepare(args)
    tmp_path.mkdir(parents=True, exist_ok=True)
    results, failed = reproduce.run_plan(plan, settings, quad, tmp_path, plots=False)
    assert not failed
    (runs,) = results.values()
    return runs['flmpc']['metrics']


def peer_metrics(record: Path) -> dict:
    """Return the case-2 metrics of the peer's plant trace (flmpc_ros.sim.metrics)."""
    data = np.load(record)
    scenario = load_scenario(resolve_scenario('case2'))
    keep = data['t'] <= scenario.duration_s + 1e-9
    t, state, torque = data['t'][keep], data['state'][keep], data['torque'][keep]
    reference = np.array([scenario.reference_at(v) for v in t])
    trace = SimpleNamespace(t=t, state=state, torque=torque, reference=reference,
                            fallback=np.zeros(len(t), dtype=bool), step_time_s=np.zeros(0))
    flmpc = read_parameter_file(config_dir() / 'flmpc.yaml')
    assert t[-1] >= scenario.duration_s - 0.01, f'trace ends at {t[-1]} s'
    return metrics.compute_metrics(trace, scenario, flmpc['torque_max'], flmpc['rate_max'])


def fly_case2(tmp: Path, domain_id: int, peer_options=(), controller=None,
              lockstep_dt: float = 0.0, release: str = '1.15') -> dict:
    """
    Fly case 2 through the peer, then kill the controller; return what was seen.

    The peer uses PX4 ``release``'s topic names; the bridge finds them (px4_version auto).
    """
    record = tmp / 'peer.npz'
    peer = start_peer(domain_id, record, '--px4-version', release, *peer_options)
    procs = {'peer': peer}
    result = {'record': record}
    try:
        with RosClient(domain_id) as ros:
            mode_times = []
            ros.node.create_subscription(
                px4_msgs.OffboardControlMode,
                topics.px4_topic(topics.PX4_OFFBOARD_CONTROL_MODE),
                lambda msg: mode_times.append(time.monotonic()),
                topics.px4_peer_qos(topics.PX4_OFFBOARD_CONTROL_MODE))
            torque_times = []
            ros.node.create_subscription(WrenchStamped, topics.TORQUE_COMMAND,
                                         lambda msg: torque_times.append(time.monotonic()),
                                         topics.qos(topics.TORQUE_COMMAND))
            engaged = []  # (arrival, data) of the bridge's autopilot/engaged
            ros.node.create_subscription(
                Bool, topics.AUTOPILOT_ENGAGED,
                lambda msg: engaged.append((time.monotonic(), msg.data)),
                topics.qos(topics.AUTOPILOT_ENGAGED))
            statuses = []
            ros.node.create_subscription(
                px4_msgs.VehicleStatus,
                px4_topics.topic_name(topics.PX4_VEHICLE_STATUS, release),
                lambda msg: statuses.append((time.monotonic(), msg.nav_state)),
                topics.px4_qos(topics.PX4_VEHICLE_STATUS))
            specs = wiring.updated(wiring.px4_dds(scenario='case2'),
                                   {'controller': controller or {}})
            procs.update(start_specs(specs, domain_id, tmp))
            streaming = bridge_report(ros, START_TIMEOUT_S,
                                      lambda values: values['streaming'] == 'True')
            assert streaming is not None, logs(procs)
            result['streaming'] = streaming
            result['engaged_before_arming'] = list(engaged)
            # refused while the stream is stopped (a loaded machine can starve the
            # controller past its state timeout for a moment): asked again, as a user would
            deadline = time.monotonic() + 20.0
            answer = call_trigger(ros, topics.PX4_ARM_OFFBOARD)
            while not answer.success and time.monotonic() < deadline:
                ros.spin_for(0.2)
                answer = call_trigger(ros, topics.PX4_ARM_OFFBOARD)
            assert answer.success, answer.message
            offboard = bridge_report(ros, 10.0, lambda v: v['offboard_active'] == 'True')
            assert offboard is not None, logs(procs)
            duration = load_scenario(resolve_scenario('case2')).duration_s
            if lockstep_dt:   # one peer sample per plant step (and a few resends)
                samples = ros.collect(topics.px4_topic(topics.PX4_VEHICLE_ODOMETRY),
                                      px4_msgs.VehicleOdometry,
                                      topics.px4_qos(topics.PX4_VEHICLE_ODOMETRY))
                ros.spin_until(lambda: len(samples) >= 1.2 * duration / lockstep_dt,
                               LOCKSTEP_TIMEOUT_S)
            else:
                ros.spin_for(duration + 1.0)
            result['before_kill'] = bridge_report(ros, 3.0)
            timeout = read_parameter_file(config_dir() / 'px4_dds_bridge.yaml')[
                'setpoint_timeout']
            killed_at = time.monotonic()
            os.killpg(procs['controller'].pid, signal.SIGKILL)
            ros.spin_for(1.5)
            result.update(mode_times=mode_times, killed_at=killed_at, torque_times=torque_times,
                          setpoint_timeout=timeout, statuses=statuses, engaged=engaged,
                          after_kill=bridge_report(ros, 3.0))
    finally:
        processes.stop_processes(list(procs.values()))
    result['peer_log'] = read_log(peer)
    result['logs'] = logs(procs)
    (tmp / 'run.log').write_text(json.dumps(result.get('before_kill'), indent=1)
                                 + result['logs'] + result['peer_log'])
    return result


@pytest.fixture(name='flown', scope='module')
def flown_fixture(tmp_path_factory):
    """Case 2, stock PX4 v1.15 (no vehicle_angular_velocity), the peer in real time."""
    return fly_case2(tmp_path_factory.mktemp('px4_dds_loop'), 92)


@pytest.fixture(name='flown_v1_16', scope='module')
def flown_v1_16_fixture(tmp_path_factory):
    """Case 2, stock PX4 v1.16 (vehicle_status_v1), the peer in real time."""
    return fly_case2(tmp_path_factory.mktemp('px4_dds_v1_16'), 91, release='1.16')


@pytest.fixture(name='flown_lockstep', scope='module')
def flown_lockstep_fixture(tmp_path_factory):
    """
    Fly case 2 with the peer in lockstep (one ts per answered torque), a step per state.

    Delay compensation is off: in lockstep the plant waits for the torque. No back-off of
    the rate bounds either: the law is then the in-process lockstep reference's own.
    """
    ts = read_parameter_file(config_dir() / 'flmpc.yaml')['ts']
    return fly_case2(tmp_path_factory.mktemp('px4_dds_lockstep'), 94,
                     ('--lockstep-dt', str(ts)),
                     {'loop_mode': 'per_state', 'delay_compensation': False,
                      'rate_margin': [0.0, 0.0, 0.0]}, ts)


def settling_report(flown, tmp_path):
    """Return {axis: (through the peer, in-process lockstep)} settling times and metrics."""
    ours = peer_metrics(flown['record'])
    reference = lockstep_reference(tmp_path)
    report = {axis: (ours['settling_time_s'][axis], reference['settling_time_s'][axis])
              for axis in AXES}
    print('settling (peer, lockstep) s:', json.dumps(report),
          'violations:', ours['constraint_violations'])
    return report, ours


# serial: once, beside the other worker, the stream rule's wall-clock timeouts stopped this
# lockstep chain and nothing settled (docs/testing.md)
@pytest.mark.serial
def test_case2_through_the_lockstep_peer_settles_as_in_lockstep(flown_lockstep, tmp_path):
    report, ours = settling_report(flown_lockstep, tmp_path)
    for axis, (mine, theirs) in report.items():
        assert mine is not None and theirs is not None, (axis, report)
        assert mine <= SETTLING_RATIO * theirs, (axis, report)
    assert ours['constraint_violations'] == 0, ours


@pytest.mark.parametrize('flight', ['flown', 'flown_v1_16'])
def test_case2_through_the_real_time_peer(flight, request, tmp_path):
    """
    Measure case 2 with the peer's plant on the wall clock (docs/px4_dds.md has figures).

    Both stock set-ups: v1.15 and v1.16's names, state from vehicle_odometry, no
    vehicle_angular_velocity; the bridge found the names itself. How well it settles
    depends on how fast this machine runs the three processes, so it is measured and
    printed here, not asserted (wall-clock performance is flmpc-bench's): the loop must
    run to the end of the scenario, on the controller's torque (not zero).
    """
    flown = request.getfixturevalue(flight)
    report, ours = settling_report(flown, tmp_path)   # peer_metrics checks the trace's length
    assert set(report) == set(AXES)
    assert flown['streaming']['px4_version'] == ('1.16' if flight == 'flown_v1_16' else '1.15')
    assert flown['streaming']['state_source'] == 'odometry'
    torque = np.load(flown['record'])['torque']
    assert np.abs(torque).max() > 0.1, 'the plant flew no torque'


def test_stream_stops_within_setpoint_timeout_of_killing_the_controller(flown):
    last_torque = max(flown['torque_times'])
    assert last_torque - flown['killed_at'] < 0.1     # SIGKILL: no output after it
    last_mode = max(flown['mode_times'])
    # stale after setpoint_timeout from the last torque, plus one stream period
    stream_period = 1.0 / read_parameter_file(config_dir() / 'px4_dds_bridge.yaml')[
        'stream_rate_hz']
    stopped_after = last_mode - last_torque
    print(f'stream stopped {stopped_after:.3f} s after the last torque')
    assert stopped_after <= flown['setpoint_timeout'] + stream_period, stopped_after
    assert flown['after_kill']['streaming'] == 'False'
    # the controller's status goes quiet with it: the first cause the gate sees
    assert flown['after_kill']['not_streaming_reason'].startswith('controller/status stale')
    # and the peer, as PX4 would, fell out of offboard once the stream stopped
    final = [nav for t, nav in flown['statuses'] if t > flown['killed_at'] + 1.0]
    assert final and final[-1] != px4_msgs.VehicleStatus.NAVIGATION_STATE_OFFBOARD


def test_bridge_says_when_px4_flies_the_torque(flown):
    # latched False from the start (a late subscriber gets it too), True once PX4 is armed
    # in offboard, False again when it falls back to Hold after the kill
    assert [data for _, data in flown['engaged_before_arming']] == [False]
    assert [data for _, data in flown['engaged']] == [False, True, False]
    became_false = flown['engaged'][-1][0]
    assert became_false > flown['killed_at']
    assert flown['before_kill']['engaged'] == 'True'
    assert flown['after_kill']['engaged'] == 'False'


def test_clean_inputs_gave_no_rejections(flown):
    values = flown['before_kill']
    for key in ('rejected_setpoints', 'rejected_odometry', 'rejected_attitude',
                'rejected_angular_velocity', 'not_sent_invalid', 'rejected_controller_status'):
        assert values[key] == '0', (key, values)
    counts = json.loads(flown['peer_log'].strip().splitlines()[-1])['counts']
    assert counts['bad_torque_setpoints'] == 0 and counts['torque_setpoints'] > 0


def test_garbage_is_dropped_and_counted_and_no_offboard_without_the_stream(tmp_path):
    """Namespaced PX4 (px4_1): no controller, so no stream; garbage in on every input."""
    domain_id = 93
    peer = start_peer(domain_id, tmp_path / 'peer.npz', '--namespace', 'px4_1')
    specs = (wiring.px4_dds(px4_namespace='px4_1')[1],)
    procs = {'peer': peer, **start_specs(specs, domain_id, tmp_path)}
    ns = 'px4_1'
    try:
        with RosClient(domain_id) as ros:
            report = bridge_report(ros, START_TIMEOUT_S,
                                   lambda v: int(v['imu_published']) > 0)
            assert report is not None, logs(procs)
            assert report['not_streaming_reason'] == 'no controller/status from the controller'
            answer = call_trigger(ros, topics.PX4_ARM_OFFBOARD)
            assert not answer.success and 'not streaming' in answer.message
            # PX4's own rule, in the peer: a direct mode command without the stream
            command_pub = ros.publisher(topics.px4_topic(topics.PX4_VEHICLE_COMMAND, ns),
                                        px4_msgs.VehicleCommand,
                                        topics.px4_qos(topics.PX4_VEHICLE_COMMAND))
            odometry_pub = ros.publisher(topics.px4_topic(topics.PX4_VEHICLE_ODOMETRY, ns),
                                         px4_msgs.VehicleOdometry,
                                         topics.px4_qos(topics.PX4_VEHICLE_ODOMETRY))
            torque_pub = ros.publisher(topics.TORQUE_COMMAND, WrenchStamped,
                                       topics.qos(topics.TORQUE_COMMAND))
            for publisher in (command_pub, odometry_pub, torque_pub):
                assert ros.wait_for_subscribers(publisher, 10.0)
            for _ in range(5):   # best effort on PX4's side: a just-matched reader may miss one
                command_pub.publish(px4_msgs.VehicleCommand(
                    command=px4_msgs.VehicleCommand.VEHICLE_CMD_DO_SET_MODE, param1=1.0,
                    param2=6.0, target_system=1, target_component=1, from_external=True))
                ros.spin_for(0.1)
            latest = ros.wait_for_message(
                topics.px4_topic(topics.PX4_VEHICLE_ODOMETRY, ns), px4_msgs.VehicleOdometry,
                topics.px4_qos(topics.PX4_VEHICLE_ODOMETRY), 10.0)
            now_us, stale_us = int(latest.timestamp), int(latest.timestamp) - 1_000_000
            level = [1.0, 0.0, 0.0, 0.0]
            for q, frame, rates, stamp in (
                    ([math.nan, 0.0, 0.0, 0.0], 1, [0.0] * 3, now_us),   # attitude unknown
                    ([0.0, 0.0, 0.0, 0.0], 1, [0.0] * 3, now_us),        # zero quaternion
                    (level, 0, [0.0] * 3, now_us),                        # pose frame unknown
                    (level, 1, [math.nan, 0.0, 0.0], now_us),             # rates unknown
                    (level, 1, [0.0] * 3, stale_us)):                     # 1 s old
                odometry_pub.publish(px4_msgs.VehicleOdometry(
                    timestamp=stamp, timestamp_sample=stamp, pose_frame=frame, q=q,
                    angular_velocity=rates))
                ros.spin_for(0.05)   # best effort, beside the peer's own 100 Hz stream
            bad = WrenchStamped()
            bad.wrench.torque.x = math.nan
            torque_pub.publish(bad)
            report = bridge_report(ros, 10.0, lambda v: int(v['rejected_odometry']) >= 4
                                   and int(v['stale_px4_samples']) >= 1
                                   and int(v['rejected_setpoints']) >= 1)
            assert report is not None, logs(procs)
            assert report['streaming'] == 'False' and report['offboard_active'] == 'False'
    finally:
        processes.stop_processes(list(procs.values()))
    counts = json.loads(read_log(peer).strip().splitlines()[-1])
    assert counts['counts']['offboard_rejected'] >= 1, counts
    assert counts['nav_state'] != px4_msgs.VehicleStatus.NAVIGATION_STATE_OFFBOARD
    assert counts['counts']['torque_setpoints'] == 0   # nothing, not even the NaN, went out


def test_without_px4_msgs_the_bridge_says_what_to_install(tmp_path):
    """An install without px4_msgs: exit 2 and one line saying where to get it."""
    # a px4_msgs package with no messages in it, first on the path: what a missing or
    # broken px4_msgs looks like to the bridge (``from px4_msgs.msg import ...`` fails)
    (tmp_path / 'px4_msgs').mkdir()
    (tmp_path / 'px4_msgs' / '__init__.py').write_text('')
    env = {**os.environ, 'PYTHONPATH': str(tmp_path)}
    done = subprocess.run([processes.installed_executable('px4_dds_bridge')], env=env,
                          capture_output=True, text=True, timeout=120)
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert done.returncode == 2, (done.returncode, lines)
    assert len(lines) == 1 and 'Traceback' not in lines[0], lines
    assert 'px4_msgs' in lines[0] and 'release' in lines[0], lines
