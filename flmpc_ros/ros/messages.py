"""
Small conversions between ROS messages and plain numbers, written once, both ways.

Stamps go to and from integer nanoseconds (the key every node and tool matches
messages by); quaternion and vector fields to lists in the order frames expects
(x, y, z, w for quaternions), and back (``set_xyz``, ``set_xyzw``, ``imu_message``,
the stamped writers). Frame conversions are ``flmpc_ros.ros.frames``'.
"""

import time

from builtin_interfaces.msg import Time
from sensor_msgs.msg import Imu

NS_PER_S = 1_000_000_000


def stamp_ns(stamp) -> int:
    """Return a builtin_interfaces/Time (a header stamp, a /clock) as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def stamp_s(stamp) -> float:
    """Return a builtin_interfaces/Time in seconds."""
    return stamp_ns(stamp) / NS_PER_S


def stamp_from_ns(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    return Time(sec=int(ns // NS_PER_S), nanosec=int(ns % NS_PER_S))


def quaternion_xyzw(q) -> list:
    """Return a geometry_msgs/Quaternion as [x, y, z, w]."""
    return [q.x, q.y, q.z, q.w]


def vector_xyz(v) -> list:
    """Return a geometry_msgs/Vector3 as [x, y, z]."""
    return [v.x, v.y, v.z]


def receipt_ns(info) -> int:
    """Return the middleware's receipt time of a message (system clock), else now."""
    received = info.get('received_timestamp') if info else None
    return received if received else time.time_ns()


def produced_monotonic(info) -> float:
    """
    Return when a message was written, on this process's monotonic clock.

    That is the writer's DDS source timestamp, never later than the middleware's receipt
    (a writer's clock ahead of ours cannot make a message younger than its arrival). An
    age from here, not from the callback, keeps a sample the middleware or the executor
    held back (a stalled process, Fast DDS waiting ~1 s on a dead peer's shared-memory
    port) from passing as fresh. Writer and reader clocks must agree: on one machine
    they do; across machines, synchronise them (chrony, PTP).
    """
    now_ns, now = time.time_ns(), time.monotonic()
    received = receipt_ns(info)
    source = info.get('source_timestamp') if info else None
    produced = min(source or received, received, now_ns)
    return now - (now_ns - produced) * 1e-9


def set_xyz(target, values) -> None:
    """Write three numbers into a geometry_msgs/Vector3 (or any x, y, z message)."""
    target.x, target.y, target.z = (float(v) for v in values)


def set_xyzw(target, xyzw) -> None:
    """Write a quaternion, ordered x, y, z, w, into a geometry_msgs/Quaternion."""
    target.x, target.y, target.z, target.w = (float(v) for v in xyzw)


def imu_message(stamp, frame_id: str, orientation_xyzw, angular_velocity_flu,
                linear_acceleration_flu=None, msg=None):
    """
    Fill a sensor_msgs/Imu (a new one unless ``msg``) with a REP 103 state; return it.

    Without ``linear_acceleration_flu`` the message says it holds no acceleration
    (REP 145: covariance[0] = -1). The other covariances are left to the caller.
    """
    if msg is None:
        msg = Imu()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    set_xyzw(msg.orientation, orientation_xyzw)
    set_xyz(msg.angular_velocity, angular_velocity_flu)
    if linear_acceleration_flu is None:
        msg.linear_acceleration_covariance[0] = -1.0
    else:
        set_xyz(msg.linear_acceleration, linear_acceleration_flu)
    return msg


def stamp_header(msg, stamp, frame_id: str):
    """Set a message's header stamp and frame id; return the message."""
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    return msg


def vector_stamped(msg, stamp, values):
    """Refill a Vector3Stamped's stamp and vector; return it."""
    msg.header.stamp = stamp
    set_xyz(msg.vector, values)
    return msg


def quaternion_stamped(msg, stamp, xyzw):
    """Refill a QuaternionStamped's stamp and quaternion; return it."""
    msg.header.stamp = stamp
    set_xyzw(msg.quaternion, xyzw)
    return msg
