"""
The controller's MAVROS drop-in output (``mavros_output``), over real DDS (domain 145).

The controller runs as its own process with its AttitudeTarget output remapped to
``/mavros/setpoint_raw/attitude``, as a MAVROS user would start it, and a state stream
from this process. Each AttitudeTarget is checked against the controller's own
``controller/attitude_target`` and ``controller/rate_target`` of the same stamp (the same
REP 103 frames: MAVROS converts to NED/FRD itself) and against the type_mask values of
MAVLink's ATTITUDE_TARGET_TYPEMASK, written out here.
"""

import math

from flmpc_ros.ros import topics
from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
from mavros_msgs.msg import AttitudeTarget
import pytest
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu
from std_msgs.msg import Float32
from support.ros_helpers import imu_msg, read_log, ros_processes_fixture, RosClient  # noqa: F401

pytestmark = pytest.mark.integration

MAVROS_TOPIC = '/mavros/setpoint_raw/attitude'
TILTED = (math.sin(0.1), 0.0, 0.0, math.cos(0.1))  # ROS roll 0.2 rad: rates are not zero
# MAVLink ATTITUDE_TARGET_TYPEMASK: body roll/pitch/yaw rate ignore 1, 2, 4; attitude 128
TYPE_MASK = {'attitude': 1 | 2 | 4, 'rates': 128, 'attitude_rates': 0}


def _stamp(msg):
    return (msg.header.stamp.sec, msg.header.stamp.nanosec)


def _matched(targets, rates, raw):
    """Pair each AttitudeTarget with the controller's targets of the same stamp."""
    by_stamp_q = {_stamp(m): m for m in targets}
    by_stamp_r = {_stamp(m): m for m in rates}
    return [(m, by_stamp_q[_stamp(m)], by_stamp_r[_stamp(m)]) for m in raw
            if _stamp(m) in by_stamp_q and _stamp(m) in by_stamp_r]


def test_attitude_target_for_mavros_per_mask_mode_thrust_and_frames(ros_processes):
    with RosClient(145) as ros:
        # per_state: one step per state, so a stamp names one step's outputs
        proc = ros_processes('controller', 145, params={'mavros_output': 'rates',
                                                        'loop_mode': 'per_state'},
                             ros_args=['-r', f'{topics.MAVROS_ATTITUDE_TARGET}:={MAVROS_TOPIC}'])
        raw = ros.collect(MAVROS_TOPIC, AttitudeTarget, QoSProfile(depth=10))  # MAVROS' QoS
        targets = ros.collect(topics.ATTITUDE_TARGET, QuaternionStamped,
                              topics.qos(topics.ATTITUDE_TARGET))
        rates = ros.collect(topics.RATE_TARGET, Vector3Stamped, topics.qos(topics.RATE_TARGET))
        state = ros.publisher(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU))
        ros.node.create_timer(0.01, lambda: state.publish(imu_msg(ros, TILTED)))
        thrust = ros.publisher(topics.THRUST_COMMAND, Float32, topics.qos(topics.THRUST_COMMAND))

        for mode in ('rates', 'attitude', 'attitude_rates'):
            if mode != 'rates':
                [result] = ros.set_parameters('/controller', {'mavros_output': mode})
                assert result.successful, result.reason
            raw.clear()
            assert ros.spin_until(lambda: len(_matched(targets, rates, raw)) >= 20, 20.0), \
                read_log(proc)
            pairs = _matched(targets, rates, raw)
            assert {m.type_mask for m, _, _ in pairs} == {TYPE_MASK[mode]}, mode
            for msg, attitude, rate in pairs:
                assert msg.thrust == pytest.approx(0.5)   # mavros_hover_thrust
                q = (msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w)
                w = (msg.body_rate.x, msg.body_rate.y, msg.body_rate.z)
                if mode == 'rates':
                    assert q == (0.0, 0.0, 0.0, 1.0)  # ignored: the identity
                else:
                    a = attitude.quaternion
                    assert q == pytest.approx((a.x, a.y, a.z, a.w), abs=1e-12)
                if mode == 'attitude':
                    assert w == (0.0, 0.0, 0.0)
                else:
                    assert w == pytest.approx((rate.vector.x, rate.vector.y, rate.vector.z),
                                              abs=1e-12)
            assert any(abs(m.body_rate.x) > 1e-4 for m, _, _ in pairs) or mode == 'attitude'

        # thrust from command/thrust: nothing while none has come (counted), then the topic's
        [result] = ros.set_parameters('/controller', {'mavros_thrust_source': 'topic'})
        assert result.successful, result.reason
        ros.spin_for(0.3)
        raw.clear()
        ros.spin_for(0.5)
        assert not raw, 'AttitudeTarget sent without a thrust'
        level = [0.62]
        ros.node.create_timer(0.02, lambda: thrust.publish(Float32(data=level[0])))
        assert ros.spin_until(lambda: len(raw) >= 10, 5.0)
        assert raw[-1].thrust == pytest.approx(0.62)
        # a thrust outside [0, 1], fresh as it is, is never sent on
        level[0] = 1.7
        ros.spin_for(0.3)
        count = len(raw)
        ros.spin_for(0.5)
        assert len(raw) == count and all(m.thrust == pytest.approx(0.62) for m in raw)

        [result] = ros.set_parameters('/controller', {'mavros_output': 'bogus'})
        assert not result.successful and 'mavros_output' in result.reason
        [result] = ros.set_parameters('/controller', {'mavros_output': 'none'})
        assert result.successful
        ros.spin_for(0.3)
        count = len(raw)
        ros.spin_for(0.5)
        assert len(raw) == count and proc.poll() is None
