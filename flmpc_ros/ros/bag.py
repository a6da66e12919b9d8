"""
rosbag2 bags (MCAP, zstd-compressed chunks) written with ``rosbags``, without rosbag2.

``BagWriter`` writes rosbag2 version 9 bags that ``ros2 bag``, rosbags and Foxglove
open. Every topic is stored with the QoS profiles its publishers offered (what
``ros2 bag play`` offers again), its type from the Jazzy type store (the type hashes
equal the installed message packages') and CDR bytes, either as an rclpy raw
subscription delivers them or as ``serialize`` builds them from rosbags' own classes.

``BagTap`` is the recording side for a node: one raw subscription per topic writes every
message to the bag and may hand the decoded message on to a callback, so a node that
already reads a topic (flmpc-closed-loop's recorder) records it without a second
subscription. A message's bag time is chosen per topic: its header stamp, the value of a
/clock message, or the middleware's receipt time (``ros2 bag record``'s choice).

Decoded values are what to compare between bags: rclpy leaves two padding bytes of a
serialized message uninitialised, so equal messages need not have equal bytes.

rclpy is imported only where a node or an rclpy QoS profile is involved, so
flmpc-reproduce writes bags from its in-process run without ROS.
"""

import importlib
from pathlib import Path
import shutil

from flmpc_ros.ros import frames, topics
import numpy as np
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

BAG_VERSION = 9
NS_PER_S = 1_000_000_000   # as flmpc_ros.ros.messages, which needs ROS to import
# the closed loop's topics and their types (flmpc-closed-loop and flmpc-reproduce --bag)
LOOP_TOPIC_TYPES = {
    topics.TRUE_STATE_IMU: 'sensor_msgs/msg/Imu',
    topics.STATE_IMU: 'sensor_msgs/msg/Imu',
    topics.STATE_ATTITUDE: 'geometry_msgs/msg/QuaternionStamped',
    topics.STATE_RATES: 'geometry_msgs/msg/Vector3Stamped',
    topics.SETPOINT_EULER: 'geometry_msgs/msg/Vector3Stamped',
    topics.TORQUE_COMMAND: 'geometry_msgs/msg/WrenchStamped',
    topics.ATTITUDE_TARGET: 'geometry_msgs/msg/QuaternionStamped',
    topics.RATE_TARGET: 'geometry_msgs/msg/Vector3Stamped',
    topics.DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    topics.CLOCK: 'rosgraph_msgs/msg/Clock',
}
HEADER, CLOCK_VALUE, RECEIPT = 'header', 'clock', 'receipt'
STAMP_RULES = (HEADER, RECEIPT)
_typestore = None


def typestore():
    """Return the ROS 2 Jazzy type store, built once per process."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def absolute(topic: str) -> str:
    """Return a topic name as a bag stores it: absolute."""
    return topic if topic.startswith('/') else '/' + topic


def _qos_time(duration) -> QosTime:
    """Return an rclpy Duration (or None) as rosbags' (sec, nsec)."""
    nanoseconds = int(getattr(duration, 'nanoseconds', 0) or 0)
    return QosTime(*divmod(nanoseconds, NS_PER_S))


def bag_qos(profile) -> Qos:
    """
    Return an rclpy QoS profile as the rosbags Qos a bag's metadata stores.

    rclpy's policy enums carry the rmw values, which rosbags' enums share.
    """
    return Qos(
        history=QosHistory(int(profile.history)), depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def declared_qos(topic: str, reliable_state: bool = False):
    """Return the QoS this package's publishers offer on ``topic``; None without rclpy."""
    try:
        return bag_qos(topics.qos(topic, reliable_state=reliable_state))
    except ImportError:
        return None


def message_class(type_name: str):
    """Return the rclpy message class of 'pkg/msg/Name'; ValueError if it is not installed."""
    try:
        package, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise ValueError(f'message type {type_name!r} is not installed') from None


def type_name_of(msg_class) -> str:
    """Return the 'pkg/msg/Name' of an rclpy message class."""
    package, kind = msg_class.__module__.split('.')[:2]
    return f'{package}/{kind}/{msg_class.__name__}'


def new_message(type_name: str, **fields):
    """Build a rosbags message object of ``type_name`` (nested fields as rosbags objects)."""
    return typestore().types[type_name](**fields)


def serialize(message, type_name: str) -> bytes:
    """Serialize one of rosbags' message objects (``new_message``) as CDR."""
    return bytes(typestore().serialize_cdr(message, type_name))


def has_header(type_name: str) -> bool:
    """Return True if messages of ``type_name`` carry a std_msgs/Header ``header``."""
    kind = typestore().types.get(type_name)
    return kind is not None and 'header' in getattr(kind, '__dataclass_fields__', {})


class BagWriter:
    """
    One rosbag2 bag being written: topics are added on first use, messages counted.

    ``storage`` is 'mcap' (default; zstd chunk compression unless ``compress`` is False)
    or 'sqlite3' (uncompressed: rosbags compresses sqlite3 bags only per file or message,
    which ``ros2 bag`` then has to undo). ``overwrite`` removes an existing bag directory
    first (rosbags never overwrites one).
    """

    def __init__(self, path, storage: str = 'mcap', compress: bool = True,
                 overwrite: bool = False):
        self.path = Path(path)
        if overwrite and self.path.exists():
            shutil.rmtree(self.path)
        plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
        if storage not in plugins:
            raise ValueError(f'storage must be mcap or sqlite3, got {storage!r}')
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=plugins[storage])
        if compress and storage == 'mcap':
            # zstd per MCAP chunk, as ros2 bag's MCAP storage presets do
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections = {}
        self.types, self.counts = {}, {}
        self.closed = False

    def add_topic(self, topic: str, type_name: str, offered_qos=()):
        """Register ``topic`` with its type and offered QoS profiles (once)."""
        topic = absolute(topic)
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(
                topic, type_name, typestore=typestore(),
                offered_qos_profiles=[qos for qos in offered_qos if qos is not None])
            self.types[topic] = type_name
            self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        """Return True once ``topic`` is registered."""
        return absolute(topic) in self._connections

    def write(self, topic: str, time_ns: int, data: bytes):
        """Write one serialized message of a registered topic at ``time_ns``."""
        if self.closed:
            return      # a late callback after the end of the run
        topic = absolute(topic)
        self._writer.write(self._connections[topic], int(time_ns), data)
        self.counts[topic] += 1

    def write_message(self, topic: str, time_ns: int, message, offered_qos=()):
        """Serialize a rosbags message object (``new_message``) and write it."""
        type_name = message.__msgtype__
        self.add_topic(topic, type_name, offered_qos)
        self.write(topic, time_ns, serialize(message, type_name))

    def close(self):
        """Finish the bag (index, metadata.yaml); safe to call twice."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self):
        """Return the open writer."""
        return self

    def __exit__(self, *exc):
        """Close the bag, also when the block raised."""
        self.close()


class BagTap:
    """
    Raw subscriptions of one node, each writing every message to a ``BagWriter``.

    A topic is registered in the bag at its first message, with the QoS profiles its
    publishers offer then (the graph's), or ``fallback_qos`` if the graph has none.
    ``stamp``: HEADER (the message's header stamp; /clock's value for a Clock; the
    receipt time for a message without a header) or RECEIPT (the middleware's receipt
    time, system clock). Messages that do not decode are written, counted in
    ``undecodable`` and stamped at receipt.
    """

    def __init__(self, node, bag: BagWriter, stamp: str = HEADER):
        if stamp not in STAMP_RULES:
            raise ValueError(f'stamp must be one of {", ".join(STAMP_RULES)}, got {stamp!r}')
        self.node, self.bag, self.stamp = node, bag, stamp
        self.undecodable = {}

    def subscribe(self, msg_class, topic: str, qos_profile, callback=None, fallback_qos=None):
        """Subscribe to ``topic``; record each message, then call ``callback(msg)`` if given."""
        from rclpy.serialization import deserialize_message
        resolved = self.node.resolve_topic_name(topic)
        type_name = type_name_of(msg_class)
        rule = self._rule(type_name)
        decode = callback is not None or rule != RECEIPT

        def on_message(raw, info):
            msg = None
            if decode:
                try:
                    msg = deserialize_message(raw, msg_class)
                except Exception:  # noqa: BLE001 - a malformed sample: counted, not fatal
                    self.undecodable[resolved] = self.undecodable.get(resolved, 0) + 1
            if not self.bag.has_topic(resolved):
                self.bag.add_topic(resolved, type_name, self._offered(resolved, fallback_qos))
            self.bag.write(resolved, self._time_ns(rule, msg, info), raw)
            if callback is not None and msg is not None:
                callback(msg)

        return self.node.create_subscription(msg_class, topic, on_message, qos_profile,
                                             raw=True)

    def _rule(self, type_name: str) -> str:
        if self.stamp == RECEIPT:
            return RECEIPT
        if type_name == 'rosgraph_msgs/msg/Clock':
            return CLOCK_VALUE
        return HEADER if has_header(type_name) else RECEIPT

    @staticmethod
    def _time_ns(rule: str, msg, info) -> int:
        from flmpc_ros.ros.messages import receipt_ns, stamp_ns
        if msg is not None and rule == HEADER:
            return stamp_ns(msg.header.stamp)
        if msg is not None and rule == CLOCK_VALUE:
            return stamp_ns(msg.clock)
        return receipt_ns(info)

    def _offered(self, resolved: str, fallback_qos) -> list:
        try:
            infos = self.node.get_publishers_info_by_topic(resolved)
        except Exception:  # noqa: BLE001 - the graph is advisory; fall back below
            infos = []
        offered = [bag_qos(info.qos_profile) for info in infos]
        return offered or ([fallback_qos] if fallback_qos is not None else [])


def summary_lines(path) -> list:
    """
    Read a bag back (rosbags) and describe it: its files, then one line per topic.

    Each topic line gives the count, the type, the first and last bag time and the
    offered reliability, so a reader sees at a glance what the run recorded.
    """
    from rosbags.rosbag2 import Reader
    path = Path(path)
    lines = [f'bag {path}:']
    for item in sorted(path.iterdir()):
        lines.append(f'  {item.name}  {item.stat().st_size:,} bytes')
    with Reader(path) as reader:
        first, last = {}, {}
        for connection, time_ns, _ in reader.messages():
            first.setdefault(connection.topic, time_ns)
            last[connection.topic] = time_ns
        width = max([len(c.topic) for c in reader.connections] + [0])
        for connection in sorted(reader.connections, key=lambda c: c.topic):
            topic = connection.topic
            qos = connection.ext.offered_qos_profiles
            reliability = qos[0].reliability.name.lower() if qos else 'no QoS'
            span = (f't {first[topic] / NS_PER_S:.3f} .. {last[topic] / NS_PER_S:.3f} s'
                    if topic in first else 'no messages')
            lines.append(f'  {topic:<{width}} {connection.msgcount:>7} x '
                         f'{connection.msgtype:<36} {span}, {reliability}')
    return lines


def read_messages(path, topic_names=None):
    """Yield (topic, time_ns, decoded message) of a bag in time order (rosbags)."""
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        connections = [c for c in reader.connections
                       if topic_names is None or c.topic in topic_names]
        for connection, time_ns, raw in reader.messages(connections=connections):
            yield connection.topic, time_ns, reader.deserialize(raw, connection.msgtype)


# ----- an in-process run as a bag (flmpc-reproduce --bag) ------------------------------------

def _header(time_ns: int, frame_id: str):
    stamp = new_message('builtin_interfaces/msg/Time', sec=int(time_ns // NS_PER_S),
                        nanosec=int(time_ns % NS_PER_S))
    return new_message('std_msgs/msg/Header', stamp=stamp, frame_id=frame_id)


def _vector(values):
    x, y, z = (float(v) for v in values)
    return new_message('geometry_msgs/msg/Vector3', x=x, y=y, z=z)


def _quaternion(q_xyzw):
    x, y, z, w = (float(v) for v in q_xyzw)
    return new_message('geometry_msgs/msg/Quaternion', x=x, y=y, z=z, w=w)


def _imu(time_ns: int, state):
    q, rates = frames.core_state_to_ros_imu(state)
    unknown = np.zeros(9)
    unknown[0] = -1.0           # REP 145: no linear acceleration
    return new_message('sensor_msgs/msg/Imu', header=_header(time_ns, topics.BODY_FRAME_ID),
                       orientation=_quaternion(q), orientation_covariance=np.zeros(9),
                       angular_velocity=_vector(rates), angular_velocity_covariance=np.zeros(9),
                       linear_acceleration=_vector((0.0, 0.0, 0.0)),
                       linear_acceleration_covariance=unknown)


def write_trace_bag(trace, path, reliable_state: bool = True) -> BagWriter:
    """
    Write an in-process run (``simulation.Trace``) as the loop's topics at simulated stamps.

    Per control step k (t = k Ts): /clock, sim/true_imu (the true state), state/imu,
    state/attitude and state/rates (what the controller measured), setpoint/euler (the
    reference it was given, REP 103) and command/torque (its output, FLU); and the true
    state at the end of the run. The frames are ``flmpc_ros.ros.frames``', as over DDS.
    The targets and /diagnostics exist only over DDS (flmpc-closed-loop's bag).
    """
    steps = int(round(trace.plant_rate_hz * trace.ts))
    qos = {topic: [declared_qos(topic, reliable_state)] for topic in LOOP_TOPIC_TYPES}
    with BagWriter(path, overwrite=True) as bag:
        for k, t in enumerate(trace.t_control):
            time_ns = int(round(t * NS_PER_S))
            clock = new_message('rosgraph_msgs/msg/Clock', clock=_header(time_ns, '').stamp)
            bag.write_message(topics.CLOCK, time_ns, clock, qos[topics.CLOCK])
            true_state = _imu(time_ns, trace.state[k * steps])
            bag.write_message(topics.TRUE_STATE_IMU, time_ns, true_state,
                              qos[topics.TRUE_STATE_IMU])
            measured = _imu(time_ns, trace.measured[k])
            bag.write_message(topics.STATE_ATTITUDE, time_ns, new_message(
                'geometry_msgs/msg/QuaternionStamped', header=measured.header,
                quaternion=measured.orientation), qos[topics.STATE_ATTITUDE])
            bag.write_message(topics.STATE_RATES, time_ns, new_message(
                'geometry_msgs/msg/Vector3Stamped', header=measured.header,
                vector=measured.angular_velocity), qos[topics.STATE_RATES])
            bag.write_message(topics.STATE_IMU, time_ns, measured, qos[topics.STATE_IMU])
            bag.write_message(topics.SETPOINT_EULER, time_ns, new_message(
                'geometry_msgs/msg/Vector3Stamped', header=_header(time_ns, topics.WORLD_FRAME_ID),
                vector=_vector(frames.core_euler_to_ros_rpy(trace.reference_control[k]))),
                qos[topics.SETPOINT_EULER])
            wrench = new_message('geometry_msgs/msg/Wrench', force=_vector((0.0, 0.0, 0.0)),
                                 torque=_vector(frames.body_frd_to_flu(trace.torque_command[k])))
            bag.write_message(topics.TORQUE_COMMAND, time_ns, new_message(
                'geometry_msgs/msg/WrenchStamped', header=_header(time_ns, topics.BODY_FRAME_ID),
                wrench=wrench), qos[topics.TORQUE_COMMAND])
        end_ns = int(round(trace.t[-1] * NS_PER_S))
        bag.write_message(topics.TRUE_STATE_IMU, end_ns, _imu(end_ns, trace.state[-1]),
                          qos[topics.TRUE_STATE_IMU])
    return bag
