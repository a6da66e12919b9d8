"""
flmpc_ros.ros.bag: bags written here read back with rosbags (an independent reader).

Every check decodes what rosbags reads and compares it with what was written: topics,
types, counts, bag times, offered QoS and field values. Bytes are never compared
(rclpy leaves two padding bytes uninitialised). rclpy's own serializer checks that the
bytes a raw subscription would hand over decode in rosbags to the same message.
"""

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.ros import bag, frames, topics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability, QosHistory, QosReliability
from rosbags.rosbag2 import Reader


def _read(path):
    """Return {topic: [(bag time ns, decoded message)]} and {topic: type} of a bag."""
    messages, types = {}, {}
    with AnyReader([path], default_typestore=bag.typestore()) as reader:
        for connection in reader.connections:
            types[connection.topic] = connection.msgtype
        for connection, time_ns, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(
                (time_ns, reader.deserialize(raw, connection.msgtype)))
    return messages, types


def test_bag_qos_carries_every_policy_of_an_rclpy_profile():
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, QoSProfile, qos_profile_sensor_data,
                           ReliabilityPolicy)
    sensor = bag.bag_qos(qos_profile_sensor_data)
    assert (sensor.reliability, sensor.history, sensor.depth) == (
        QosReliability.BEST_EFFORT, QosHistory.KEEP_LAST, 5)
    latched = bag.bag_qos(QoSProfile(depth=3, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                     deadline=Duration(seconds=1, nanoseconds=250)))
    assert latched.reliability == QosReliability.RELIABLE
    assert latched.durability == QosDurability.TRANSIENT_LOCAL
    assert (latched.depth, tuple(latched.deadline)) == (3, (1, 250))
    # the package's declared profiles: state best effort unless lockstep, commands reliable
    assert bag.declared_qos(topics.STATE_IMU).reliability == QosReliability.BEST_EFFORT
    assert bag.declared_qos(topics.STATE_IMU, True).reliability == QosReliability.RELIABLE
    assert bag.declared_qos(topics.TORQUE_COMMAND).reliability == QosReliability.RELIABLE


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_writer_round_trip_topics_types_counts_stamps_and_qos(tmp_path, storage):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import serialize_message
    path = tmp_path / 'bag'
    torques = np.random.default_rng(3).normal(size=(40, 3))
    with bag.BagWriter(path, storage=storage) as writer:
        writer.add_topic(topics.TORQUE_COMMAND, 'geometry_msgs/msg/WrenchStamped',
                         [bag.declared_qos(topics.TORQUE_COMMAND)])
        for k, torque in enumerate(torques):
            msg = WrenchStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * 10_000_000, 10 ** 9)
            msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = torque.tolist()
            writer.write(topics.TORQUE_COMMAND, k * 10_000_000, serialize_message(msg))
        clock = bag.new_message('rosgraph_msgs/msg/Clock', clock=bag.new_message(
            'builtin_interfaces/msg/Time', sec=2, nanosec=5))
        writer.write_message(topics.CLOCK, 2_000_000_005, clock, [bag.declared_qos(topics.CLOCK)])
    assert writer.counts == {'/command/torque': 40, '/clock': 1}
    messages, types = _read(path)
    assert types == {'/command/torque': 'geometry_msgs/msg/WrenchStamped',
                     '/clock': 'rosgraph_msgs/msg/Clock'}
    times = [t for t, _ in messages['/command/torque']]
    assert times == [k * 10_000_000 for k in range(40)]
    decoded = np.array([[m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                        for _, m in messages['/command/torque']])
    np.testing.assert_array_equal(decoded, torques)
    assert [m.header.stamp.nanosec for _, m in messages['/command/torque']][:2] == [0, 10_000_000]
    assert messages['/clock'][0][0] == 2_000_000_005
    assert (messages['/clock'][0][1].clock.sec, messages['/clock'][0][1].clock.nanosec) == (2, 5)
    with Reader(path) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert reader.message_count == 41
    assert qos['/command/torque'][0].reliability == QosReliability.RELIABLE
    assert qos['/command/torque'][0].depth == 10


def test_mcap_chunks_are_zstd_compressed(tmp_path):
    from rosbags.rosbag2.storage_mcap import McapReader  # noqa: F401 - the reader exists
    path = tmp_path / 'bag'
    with bag.BagWriter(path) as writer:
        for k in range(2000):
            writer.write_message('/x', k, bag.new_message(
                'geometry_msgs/msg/Vector3Stamped', header=bag._header(k, 'map'),
                vector=bag._vector((k, 0.0, 0.0))))
    data = (path / 'bag.mcap').read_bytes()
    assert b'zstd' in data
    # 2000 messages of 48+ bytes each: compressed they take well under the raw size
    assert len(data) < 2000 * 48
    assert len(_read(path)[0]['/x']) == 2000


def test_writer_refuses_an_existing_bag_unless_overwrite(tmp_path):
    path = tmp_path / 'bag'
    bag.BagWriter(path).close()
    with pytest.raises(Exception, match='exists'):
        bag.BagWriter(path)
    bag.BagWriter(path, overwrite=True).close()
    with pytest.raises(ValueError, match='storage'):
        bag.BagWriter(tmp_path / 'other', storage='rosbag1')


def test_message_class_and_type_name():
    from sensor_msgs.msg import Imu
    assert bag.message_class('sensor_msgs/msg/Imu') is Imu
    assert bag.type_name_of(Imu) == 'sensor_msgs/msg/Imu'
    with pytest.raises(ValueError, match='not installed'):
        bag.message_class('no_such_msgs/msg/Thing')
    assert bag.has_header('sensor_msgs/msg/Imu')
    assert not bag.has_header('rosgraph_msgs/msg/Clock')


def test_trace_bag_holds_the_in_process_run_at_simulated_stamps(tmp_path):
    """flmpc-reproduce --bag: decoded torque and true state equal the trace's."""
    from flmpc_ros.core.controllers import make_controller
    settings = load_controller_settings()
    quad = load_quadrotor_params()
    scenario = load_scenario(builtin_scenario_path(2))
    scenario = type(scenario)(**{**scenario.__dict__, 'duration_s': 0.5})
    trace = run_closed_loop(scenario, make_controller('flmpc', settings, quad), quad,
                            settings['ts'])
    path = tmp_path / 'bag'
    bag.write_trace_bag(trace, path)
    messages, types = _read(path)
    steps = len(trace.t_control)
    assert set(types) == {'/clock', '/sim/true_imu', '/state/imu', '/state/attitude',
                          '/state/rates', '/setpoint/euler', '/command/torque'}
    for topic in types:
        expected = steps + (1 if topic == '/sim/true_imu' else 0)
        assert len(messages[topic]) == expected, topic
    stamps = [t for t, _ in messages['/command/torque']]
    assert stamps == [int(round(t * 1e9)) for t in trace.t_control]
    torque_flu = np.array([[m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                           for _, m in messages['/command/torque']])
    # FLU -> FRD is (x, -y, -z), written out here rather than taken from frames
    np.testing.assert_allclose(torque_flu * [1.0, -1.0, -1.0], trace.torque_command, atol=0)
    per_step = int(round(trace.plant_rate_hz * trace.ts))
    for k in (0, steps // 2, steps - 1):
        _, imu = messages['/sim/true_imu'][k]
        o, w = imu.orientation, imu.angular_velocity
        state = frames.ros_imu_to_core_state((o.x, o.y, o.z, o.w), (w.x, w.y, w.z))
        expected = trace.state[k * per_step]
        np.testing.assert_allclose(state[3:], expected[3:], atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (state[:3] - expected[:3]))), 0.0,
                                   atol=1e-9)
    lines = bag.summary_lines(path)
    assert lines[0].startswith('bag ')
    assert any('/command/torque' in line and f'{steps} x' in line for line in lines)
