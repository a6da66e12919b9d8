"""
Bags recorded over real DDS, read back with rosbags (an independent reader).

flmpc-closed-loop (lockstep) records every topic of the loop into <out>/bag; the run
here goes on beside two busy processes, so the 2-core machine is loaded, and the bag must
still hold every lockstep message: every state, setpoint, torque, target and /clock
stamp of the run. Its decoded torque must equal the CSV trace of the same run. The
``recorder`` executable records topics that this test publishes. Values are compared
decoded, never as bytes. Each test uses its own ROS_DOMAIN_ID (82, 83).
"""

import json
import math
from pathlib import Path
import subprocess
import sys

from flmpc_ros.ros import bag, topics
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosReliability
from rosbags.rosbag2 import Reader
from support.ros_helpers import read_log, ros_environment, RosClient, start_node, stop

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RUN_TIMEOUT_S = 240.0
PERIOD_NS = 10_000_000          # config/flmpc.yaml ts
BUSY_PROCESSES = 2
LOCKSTEP_TOPICS = ('/sim/true_imu', '/state/imu', '/state/attitude', '/state/rates',
                   '/setpoint/euler', '/command/torque', '/controller/attitude_target',
                   '/controller/rate_target')
LOOP_TOPICS_AND_CLOCK = LOCKSTEP_TOPICS + ('/clock',)


def _decoded(path: Path) -> dict:
    """Return {topic: [(bag time, message)]} of a bag, decoded by rosbags."""
    found = {}
    with AnyReader([path], default_typestore=bag.typestore()) as reader:
        for connection, time_ns, raw in reader.messages():
            found.setdefault(connection.topic, []).append(
                (time_ns, reader.deserialize(raw, connection.msgtype)))
    return found


def _stamp(msg) -> int:
    stamp = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
    return stamp.sec * 10 ** 9 + stamp.nanosec


@pytest.fixture(scope='module')
def loaded_run(tmp_path_factory):
    """Run flmpc-closed-loop (case 2, FLMPC, lockstep) beside busy processes."""
    out = tmp_path_factory.mktemp('closed_loop')
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(BUSY_PROCESSES)]
    try:
        done = subprocess.run(
            [sys.executable, '-m', 'flmpc_ros.ros.closed_loop', '--domain-id', '82',
             '--out', str(out)], capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
            env=ros_environment(82), stdin=subprocess.DEVNULL)
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
    assert done.returncode == 0, done.stdout + done.stderr
    return out, done.stdout


def test_loop_bag_holds_every_topic_with_its_type_qos_and_stamps(loaded_run):
    out, stdout = loaded_run
    path = out / 'bag'
    assert (path / 'metadata.yaml').is_file() and (path / 'bag.mcap').is_file()
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        offered = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    expected_types = {bag.absolute(topic): kind for topic, kind in bag.LOOP_TOPIC_TYPES.items()}
    assert types == expected_types
    for topic in types:     # lockstep: every topic's publisher offered reliable
        assert offered[topic] and offered[topic][0].reliability == QosReliability.RELIABLE
    messages = _decoded(path)
    assert {topic: len(found) for topic, found in messages.items()} == counts
    info = json.loads((out / 'run_info.json').read_text())
    assert info['bag_messages'] == counts
    # the printed summary: the file list, then one line per topic with its count
    for topic, count in counts.items():
        assert any(line.strip().startswith(topic) and f' {count} x ' in line
                   for line in stdout.splitlines()), topic
    assert 'bag.mcap' in stdout
    for topic, found in messages.items():
        # bag time = header stamp (/clock: its value), in order of arrival
        assert all(time_ns == _stamp(msg) for time_ns, msg in found), topic


def test_loaded_run_kept_every_lockstep_message(loaded_run):
    out, _ = loaded_run
    messages = _decoded(out / 'bag')
    info = json.loads((out / 'run_info.json').read_text())
    steps = info['control_steps']
    wanted = {k * PERIOD_NS for k in range(steps + 1)}   # t = 0 .. duration
    for topic in LOOP_TOPICS_AND_CLOCK:
        stamps = {_stamp(msg) for _, msg in messages[topic]}
        assert wanted <= stamps, (topic, sorted(wanted - stamps)[:5])
    # the controller sent one torque per state, the record kept each once at least
    assert len({_stamp(m) for _, m in messages['/command/torque']}) == steps + 1


def test_decoded_torque_equals_the_csv_trace_of_the_run(loaded_run):
    out, _ = loaded_run
    (scenario, runs), = json.loads((out / 'metrics.json').read_text()).items()
    (controller, _), = runs.items()
    table = np.genfromtxt(out / f'{scenario}_{controller}.csv', delimiter=',', names=True)
    first = {}
    for _, msg in _decoded(out / 'bag')['/command/torque']:
        t = msg.wrench.torque
        first.setdefault(_stamp(msg), (t.x, t.y, t.z))
    # the CSV rows are the states; each holds the torque commanded at its stamp (in FRD:
    # FLU's y and z negated), the last row repeats the one before
    rows = len(table) - 1
    bag_frd = np.array([first[k * PERIOD_NS] for k in range(rows)]) * [1.0, -1.0, -1.0]
    csv = np.column_stack([table['U1'], table['U2'], table['U3']])
    np.testing.assert_allclose(csv[:rows], bag_frd, rtol=1e-8, atol=1e-12)   # CSV: %.9g
    np.testing.assert_array_equal(table['t'][:rows], np.arange(rows) * PERIOD_NS / 1e9)
    assert math.isclose(table['t'][-1], rows * PERIOD_NS / 1e9)


def test_recorder_records_chosen_topics_with_their_qos(tmp_path):
    from geometry_msgs.msg import QuaternionStamped
    from rclpy.duration import Duration
    from sensor_msgs.msg import Imu
    output = tmp_path / 'bag'
    recorder = start_node('recorder', 83, params={
        'output': str(output), 'stamps': 'header',
        'topics': f'{topics.AUTOPILOT_IMU},{topics.AUTOPILOT_TARGET_ECHO},never/published'})
    try:
        with RosClient(83) as client:
            reliable = client.publisher(topics.AUTOPILOT_TARGET_ECHO, QuaternionStamped,
                                        topics.qos(topics.AUTOPILOT_TARGET_ECHO))
            sensor = client.publisher(topics.AUTOPILOT_IMU, Imu, topics.qos(topics.AUTOPILOT_IMU))
            assert client.wait_for_subscribers(reliable, 30.0), read_log(recorder)
            assert client.wait_for_subscribers(sensor, 30.0), read_log(recorder)
            for k in range(50):
                target, imu = QuaternionStamped(), Imu()
                target.header.stamp.sec = imu.header.stamp.sec = 100 + k
                target.quaternion.w = imu.orientation.w = 1.0
                target.quaternion.x = 0.01 * k
                reliable.publish(target)
                sensor.publish(imu)
                client.spin_for(0.01)
            assert reliable.wait_for_all_acked(Duration(seconds=10.0))
            client.spin_for(0.5)
    finally:
        code = stop(recorder)
    log = read_log(recorder)
    assert code == 0, log
    assert 'never/published: never published' in log
    messages = _decoded(output)
    echo = messages['/autopilot/attitude_target']
    assert [_stamp(m) for _, m in echo] == [(100 + k) * 10 ** 9 for k in range(50)]
    assert [t for t, _ in echo] == [(100 + k) * 10 ** 9 for k in range(50)]   # header stamps
    np.testing.assert_allclose([m.quaternion.x for _, m in echo], 0.01 * np.arange(50))
    # best effort on localhost: what arrived is a subset of what was sent, in order
    imu_stamps = [_stamp(m) for _, m in messages['/autopilot/imu']]
    assert imu_stamps and imu_stamps == sorted(imu_stamps)
    assert set(imu_stamps) <= {(100 + k) * 10 ** 9 for k in range(50)}
    with Reader(output) as reader:
        offered = {c.topic: c.ext.offered_qos_profiles[0].reliability for c in reader.connections}
    assert offered == {'/autopilot/attitude_target': QosReliability.RELIABLE,
                       '/autopilot/imu': QosReliability.BEST_EFFORT}
