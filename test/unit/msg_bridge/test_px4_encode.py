"""
msg_bridge.px4_encode and mavros_encode: every conversion against hand-written frames.

The references are rotation matrices written out here (T = NED<-ENU, F = FLU<-FRD and
the Z-Y-X Euler matrices), never the module's own helpers; scipy only turns a matrix
into a quaternion and back.
"""

import math

from flmpc_ros.ros import topics
from msg_bridge import encode, mavros_encode, px4_encode
from msg_bridge.setpoints import Stamped
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
F_FLU_FRD = np.diag([1.0, -1.0, -1.0])
ATTITUDES = [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-1.2, 0.7, -2.9), (0.05, 1.4, 3.1)]


def euler_matrix(roll, pitch, yaw):
    """R = Rz(yaw) Ry(pitch) Rx(roll), written out."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def wxyz(matrix):
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return np.array([w, x, y, z])


def matrix_of_xyzw(q):
    return Rotation.from_quat(q).as_matrix()


def matrix_of_wxyz(q):
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()


@pytest.mark.parametrize('euler', ATTITUDES)
def test_px4_attitude_to_ros_and_back(euler):
    r_ned_frd = euler_matrix(*euler)
    q_px4 = wxyz(r_ned_frd)
    state = px4_encode.ros_state(q_px4, (0.0, 0.0, 0.0))
    # REP 103 attitude: R_enu_flu = T^-1 R_ned_frd F^-1, with T and F their own inverses
    np.testing.assert_allclose(matrix_of_xyzw(state.orientation_xyzw),
                               T_NED_ENU @ r_ned_frd @ F_FLU_FRD, atol=1e-12)
    back = px4_encode.px4_attitude(state.orientation_xyzw)
    np.testing.assert_allclose(matrix_of_wxyz(back), r_ned_frd, atol=1e-12)


def test_level_north_is_ros_yaw_90_degrees():
    state = px4_encode.ros_state((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    s = math.sqrt(0.5)
    assert np.allclose(np.abs(state.orientation_xyzw), [0.0, 0.0, s, s])


def test_rates_frd_to_flu_and_back():
    state = px4_encode.ros_state((1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 0.3))
    np.testing.assert_allclose(state.angular_velocity_flu, F_FLU_FRD @ [0.1, 0.2, 0.3])
    np.testing.assert_allclose(px4_encode.rates_setpoint_fields(state.angular_velocity_flu),
                               [0.1, 0.2, 0.3])


@pytest.mark.parametrize('q', [(math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0),
                               (2.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
def test_garbage_quaternions_are_refused(q):
    with pytest.raises(ValueError):
        px4_encode.ros_state(q, (0.0, 0.0, 0.0))


def test_garbage_rates_are_refused():
    with pytest.raises(ValueError):
        px4_encode.ros_state((1.0, 0.0, 0.0, 0.0), (0.0, math.inf, 0.0))


def test_torque_is_frd_and_normalized_per_axis():
    torque_flu = np.array([0.1, 0.2, 0.3])
    limits = (1.0, 0.5, 2.0)
    xyz, clamped = px4_encode.normalized_torque(torque_flu, limits)
    expected_frd = F_FLU_FRD @ torque_flu
    np.testing.assert_allclose(xyz, expected_frd / limits)
    assert not clamped
    # and back: PX4's normalized FRD torque -> N*m FRD -> FLU
    back_frd = px4_encode.torque_from_normalized(xyz, limits)
    np.testing.assert_allclose(F_FLU_FRD @ back_frd, torque_flu)


def test_torque_is_clamped_and_says_so():
    xyz, clamped = px4_encode.normalized_torque((3.0, -0.2, 5.0), (1.0, 1.0, 1.0))
    assert clamped
    assert xyz == [1.0, 0.2, -1.0]


@pytest.mark.parametrize('torque, limits', [((math.nan, 0.0, 0.0), (1.0, 1.0, 1.0)),
                                            ((0.0, 0.0, 0.0), (1.0, 0.0, 1.0)),
                                            ((0.0, 0.0), (1.0, 1.0, 1.0))])
def test_bad_torque_or_limits_are_refused(torque, limits):
    with pytest.raises(ValueError):
        px4_encode.normalized_torque(torque, limits)


def test_thrust_is_minus_z_and_newton_goes_through_hover_thrust():
    assert px4_encode.thrust_body(0.4) == [0.0, 0.0, -0.4]
    with pytest.raises(ValueError):
        px4_encode.thrust_body(1.2)
    scaling = px4_encode.newton_scaling(0.5, 9.81)
    assert scaling * 9.81 == pytest.approx(0.5)     # hover force -> hover thrust
    assert scaling * 4.905 == pytest.approx(0.25)
    with pytest.raises(ValueError):
        px4_encode.newton_scaling(0.5, 0.0)


@pytest.mark.parametrize('euler', ATTITUDES[:3])
def test_attitude_setpoint_fields(euler):
    r_ned_frd = euler_matrix(*euler)
    q_ros = Rotation.from_matrix(T_NED_ENU @ r_ned_frd @ F_FLU_FRD).as_quat()
    fields = px4_encode.attitude_setpoint_fields(q_ros)
    np.testing.assert_allclose(matrix_of_wxyz(fields.q_d), r_ned_frd, atol=1e-12)
    np.testing.assert_allclose((fields.roll_body, fields.pitch_body, fields.yaw_body), euler,
                               atol=1e-12)


def test_offboard_flags_one_per_mode():
    for mode in px4_encode.MODES:
        flags = px4_encode.offboard_flags(mode)
        assert [name for name, on in flags.items() if on] == [mode]
    with pytest.raises(ValueError):
        px4_encode.offboard_flags('position')


def test_offboard_flags_are_the_message_fields():
    msg = pytest.importorskip('px4_msgs.msg')
    fields = list(msg.OffboardControlMode.get_fields_and_field_types())
    assert fields == ['timestamp', *px4_encode.OFFBOARD_FLAGS]


def test_px4_topic_names():
    assert topics.px4_topic(topics.PX4_VEHICLE_STATUS) == '/fmu/out/vehicle_status'
    assert topics.px4_topic(topics.PX4_VEHICLE_STATUS, 'px4_1', 1) == \
        '/px4_1/fmu/out/vehicle_status_v1'
    assert topics.px4_topic(topics.PX4_TORQUE_SETPOINT, '/px4_2/') == \
        '/px4_2/fmu/in/vehicle_torque_setpoint'
    with pytest.raises(ValueError):
        topics.px4_topic('fmu/out/vehicle_gps_position')   # not a topic of this package


def test_px4_qos():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    out = topics.px4_qos(topics.PX4_VEHICLE_ATTITUDE)
    assert out.reliability == ReliabilityPolicy.BEST_EFFORT
    assert out.durability == DurabilityPolicy.TRANSIENT_LOCAL
    peer_in = topics.px4_peer_qos(topics.PX4_TORQUE_SETPOINT)
    assert peer_in.reliability == ReliabilityPolicy.BEST_EFFORT
    assert peer_in.durability == DurabilityPolicy.VOLATILE


def test_time_base_tracks_the_least_delayed_sample():
    base = px4_encode.Px4TimeBase(reset_after_s=2.0)
    assert not base.synced and base.now_us(5.0) == 0
    base.observe(10_000_000, 100.0)            # PX4 at 10 s when local is 100 s (delayed)
    base.observe(10_010_000, 100.005)          # 5 ms later locally, 10 ms later in PX4
    assert base.now_us(100.005) == 10_010_000  # the less-delayed sample wins
    base.observe(9_000_000, 100.01)            # a late (1 s old) sample: no pull back
    assert base.now_us(100.01) == 10_015_000
    assert base.age_s(9_000_000, 100.01) == pytest.approx(1.015)
    base.observe(1_000, 100.02)                # 10 s back: PX4 restarted
    assert base.resets == 1 and base.now_us(100.02) == 1_000


def test_sample_log_is_bounded():
    log = px4_encode.SampleLog(size=3)
    for i in range(5):
        log.add(100 + i, 1000 + i)
    assert log.sample_for(100) is None and log.sample_for(104) == 1004


def test_px4_setpoints_reuse_the_mavlink_staleness_rule():
    bridge = pytest.importorskip('msg_bridge.px4_dds_bridge')
    values = {**bridge.shipped_defaults(), 'setpoint_timeout': 0.2}
    cache = bridge.px4_setpoints(bridge.Settings(bridge.PX4_DDS_SCHEMA, values))
    assert cache.stale_reason(0.0) == 'torque setpoint stale'
    cache.torque = Stamped(((0.0, 0.0, 0.0), 0), 10.0)
    assert cache.stale_reason(10.1) == '' and cache.age(10.1) == pytest.approx(0.1)
    assert cache.stale_reason(10.25) == 'torque setpoint stale'
    rates = bridge.px4_setpoints(bridge.Settings(bridge.PX4_DDS_SCHEMA,
                                                 {**values, 'mode': 'body_rate'}))
    assert rates.stale_reason(0.0) == 'rate setpoint stale'


@pytest.mark.parametrize('change', [{'px4_namespace': '1px4'}, {'px4_namespace': 'a b'},
                                    {'px4_version': '1.14'}, {'state_source': 'gps'},
                                    {'thrust_units': 'newton'},
                                    {'stream_rate_hz': 5.0},
                                    {'torque_max_nm': [1.0, 0.0, 1.0]}])
def test_bad_settings_are_refused_with_a_reason(change):
    bridge = pytest.importorskip('msg_bridge.px4_dds_bridge')
    with pytest.raises(ValueError, match=r'\S'):
        bridge.Settings(bridge.PX4_DDS_SCHEMA, {**bridge.shipped_defaults(), **change},
                        bridge.check_px4_dds_settings)


def test_shipped_defaults_are_valid():
    bridge = pytest.importorskip('msg_bridge.px4_dds_bridge')
    settings = bridge.Settings(bridge.PX4_DDS_SCHEMA, bridge.shipped_defaults(),
                               bridge.check_px4_dds_settings)
    assert settings['stream_rate_hz'] >= 10.0


@pytest.mark.parametrize('mask_mode', encode.MASK_MODES)
def test_mavros_attitude_target_mask_and_frames(mask_mode):
    q_ros = Rotation.from_euler('xyz', [0.1, -0.2, 0.7]).as_quat()
    fields = mavros_encode.attitude_target_fields(mask_mode, q_ros, (0.1, 0.2, 0.3), 0.6)
    assert fields.type_mask == encode.type_mask_for(mask_mode)
    if encode.uses_attitude(mask_mode):
        np.testing.assert_allclose(fields.orientation_xyzw, q_ros)   # ROS frame, untouched
    else:
        assert fields.orientation_xyzw == (0.0, 0.0, 0.0, 1.0)
    expected_rates = (0.1, 0.2, 0.3) if encode.uses_rates(mask_mode) else (0.0, 0.0, 0.0)
    np.testing.assert_allclose(fields.body_rate_flu, expected_rates)
    assert fields.thrust == pytest.approx(0.6)


def test_mavros_mask_constants_are_mavlinks():
    msg = pytest.importorskip('mavros_msgs.msg')
    target = msg.AttitudeTarget
    assert (target.IGNORE_ROLL_RATE | target.IGNORE_PITCH_RATE | target.IGNORE_YAW_RATE,
            target.IGNORE_THRUST, target.IGNORE_ATTITUDE) == (
        encode.RATES_IGNORE, encode.THROTTLE_IGNORE, encode.ATTITUDE_IGNORE)
    assert list(target.get_fields_and_field_types()) == [
        'header', 'type_mask', 'orientation', 'body_rate', 'thrust']


@pytest.mark.parametrize('args', [('attitude', (0.0, 0.0, 0.0, 0.0), None, 0.5),
                                  ('rates', None, (math.nan, 0.0, 0.0), 0.5),
                                  ('attitude_rates', (0.0, 0.0, 0.0, 1.0), (0, 0, 0), 1.5)])
def test_mavros_attitude_target_refuses_garbage(args):
    with pytest.raises(ValueError):
        mavros_encode.attitude_target_fields(*args)


@pytest.mark.parametrize('euler', ATTITUDES)
def test_px4_quaternion_closed_form_is_the_rotation_form(euler):
    from flmpc_ros.ros import frames
    q_px4 = wxyz(euler_matrix(*euler))
    np.testing.assert_allclose(matrix_of_xyzw(frames.px4_quaternion_to_ros(q_px4)),
                               matrix_of_xyzw(frames.mavlink_quaternion_to_ros(q_px4)),
                               atol=1e-12)
