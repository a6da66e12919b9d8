"""
Tests of msg_bridge.encode: SET_ATTITUDE_TARGET fields, type_mask and read-back.

Frame expectations are computed here independently of flmpc_ros.ros.frames, from the
matrices T = NED<-ENU and F = FLU<-FRD (R_ned_frd = T R_enu_flu F), and the
messages are packed and parsed by pymavlink, so that a CRC or field error shows.
"""

import dataclasses
import math

from msg_bridge import encode
from msg_bridge import link  # noqa: F401  (sets MAVLINK20 before pymavlink is used)
import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc
import pytest
from scipy.spatial.transform import Rotation

T_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
F_FLU_FRD = np.diag([1.0, -1.0, -1.0])
SQRT_HALF = math.sqrt(0.5)


def _mav(system=1, component=191):
    return mavlink.MAVLink(None, system, component)


def _expected_mavlink_q(q_ros_xyzw):
    """Independent ENU/FLU -> NED/FRD quaternion (w, x, y, z), w >= 0."""
    r_ned_frd = T_NED_ENU @ Rotation.from_quat(q_ros_xyzw).as_matrix() @ F_FLU_FRD
    x, y, z, w = Rotation.from_matrix(r_ned_frd).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def _same_rotation(q1, q2, atol=1e-6):
    """Quaternions (same component order) equal up to sign."""
    q1, q2 = np.asarray(q1, float), np.asarray(q2, float)
    return np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol)


def _ros_q_from_rpy(roll, pitch, yaw):
    return Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_quat()


def _roundtrip(msg, mav=None):
    """Pack with pymavlink and parse with a fresh strict parser (CRC checked)."""
    data = msg.pack(mav or _mav())
    parser = mavlink.MAVLink(None)
    parsed = parser.parse_buffer(bytearray(data))
    assert parsed is not None and len(parsed) == 1
    return bytes(data), parsed[0]


# ----- type_mask ---------------------------------------------------------------------------

@pytest.mark.parametrize('mode, mask', [('attitude', 7), ('rates', 128), ('attitude_rates', 0)])
def test_type_mask_per_mode(mode, mask):
    assert encode.type_mask_for(mode) == mask
    assert not encode.type_mask_for(mode) & encode.THROTTLE_IGNORE


def test_type_mask_never_throttle_ignore_nor_partial_rate_bits():
    for bad in (64, 64 | 7, 1, 2, 4, 3, 5, 6, 128 | 7):
        with pytest.raises(ValueError):
            encode.check_type_mask(bad)
    for good in (0, 7, 128):
        encode.check_type_mask(good)


def test_unknown_mask_mode_refused():
    with pytest.raises(ValueError, match='mask_mode'):
        encode.type_mask_for('throttle')


# ----- the two named poses -----------------------------------------------------------------

def test_level_facing_north_is_identity_quaternion():
    q_ros = _ros_q_from_rpy(0.0, 0.0, math.pi / 2)  # ROS yaw +90 deg: facing north
    fields = encode.attitude_target_fields('attitude', q_ros, thrust=0.5)
    assert np.allclose(fields.q_wxyz, (1.0, 0.0, 0.0, 0.0), atol=1e-12)


def test_ros_yaw_zero_facing_east_is_ned_yaw_plus_90():
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0), thrust=0.5)
    assert np.allclose(fields.q_wxyz, (SQRT_HALF, 0.0, 0.0, SQRT_HALF), atol=1e-12)
    w, x, y, z = fields.q_wxyz
    yaw, pitch, roll = Rotation.from_quat([x, y, z, w]).as_euler('ZYX')
    assert yaw == pytest.approx(math.pi / 2) and abs(roll) < 1e-12 and abs(pitch) < 1e-12


# ----- random poses and body rates, both ways ----------------------------------------------

def test_random_poses_match_independent_conversion_and_read_back():
    rng = np.random.default_rng(4)
    mav = _mav()
    for q_ros in Rotation.random(200, random_state=rng).as_quat():
        fields = encode.attitude_target_fields('attitude', q_ros, thrust=0.5)
        assert np.allclose(fields.q_wxyz, _expected_mavlink_q(q_ros), atol=1e-9)
        assert fields.q_wxyz[0] >= 0.0 and math.isclose(np.linalg.norm(fields.q_wxyz), 1.0)
        # the autopilot reports that attitude back: ROS must get the pose it sent
        report = mav.attitude_quaternion_encode(0, *fields.q_wxyz, 0.0, 0.0, 0.0)
        _, parsed = _roundtrip(report, mav)
        reading = encode.imu_from_attitude_quaternion(parsed)
        assert _same_rotation(reading.orientation_xyzw, q_ros, atol=1e-6)  # float32 on the wire


def test_body_rates_flu_to_frd_and_back():
    fields = encode.attitude_target_fields('rates', rates_flu=(0.1, 0.2, 0.3), thrust=0.5)
    assert fields.body_rates_frd == pytest.approx((0.1, -0.2, -0.3))
    rng = np.random.default_rng(5)
    mav = _mav()
    for rates_flu in rng.uniform(-5.0, 5.0, size=(50, 3)):
        fields = encode.attitude_target_fields('rates', rates_flu=rates_flu, thrust=0.5)
        expected_frd = F_FLU_FRD @ rates_flu  # F is its own inverse
        assert np.allclose(fields.body_rates_frd, expected_frd)
        report = mav.attitude_quaternion_encode(0, 1.0, 0.0, 0.0, 0.0, *fields.body_rates_frd)
        _, parsed = _roundtrip(report, mav)
        reading = encode.imu_from_attitude_quaternion(parsed)
        assert np.allclose(reading.angular_velocity_flu, rates_flu, atol=1e-5)


def test_attitude_euler_fallback_agrees_with_quaternion():
    rng = np.random.default_rng(6)
    mav = _mav()
    for roll, pitch, yaw in rng.uniform([-1.0, -1.0, -3.0], [1.0, 1.0, 3.0], size=(50, 3)):
        x, y, z, w = Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_quat()  # NED/FRD
        _, by_quaternion = _roundtrip(mav.attitude_quaternion_encode(0, w, x, y, z, 0.1, 0.2, 0.3))
        _, by_euler = _roundtrip(mav.attitude_encode(0, roll, pitch, yaw, 0.1, 0.2, 0.3))
        a = encode.imu_from_attitude_quaternion(by_quaternion)
        b = encode.imu_from_attitude(by_euler)
        assert _same_rotation(a.orientation_xyzw, b.orientation_xyzw, atol=1e-5)
        assert np.allclose(a.angular_velocity_flu, (0.1, -0.2, -0.3), atol=1e-6)
        assert np.allclose(b.angular_velocity_flu, a.angular_velocity_flu, atol=1e-6)


def test_read_back_known_pose_in_rep103():
    """Level facing north in NED reads back as ROS yaw +90 deg; pitch up reads as ROS -pitch."""
    mav = _mav()
    _, north = _roundtrip(mav.attitude_quaternion_encode(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    yaw, pitch, roll = Rotation.from_quat(
        encode.imu_from_attitude_quaternion(north).orientation_xyzw).as_euler('ZYX')
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-6)
    _, nose_up = _roundtrip(mav.attitude_encode(0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0))
    yaw, pitch, roll = Rotation.from_quat(
        encode.imu_from_attitude(nose_up).orientation_xyzw).as_euler('ZYX')
    assert (roll, pitch, yaw) == pytest.approx((0.0, -0.3, math.pi / 2), abs=1e-6)


def test_highres_imu_specific_force_to_flu():
    mav = _mav()
    msg = mav.highres_imu_encode(0, 0.1, 0.2, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    _, parsed = _roundtrip(msg, mav)
    assert encode.acceleration_from_highres_imu(parsed) == pytest.approx((0.1, -0.2, 9.81))


def test_attitude_target_echo():
    mav = _mav()
    q_ros = _ros_q_from_rpy(0.2, -0.1, 1.0)
    fields = encode.attitude_target_fields('attitude_rates', q_ros, (0.1, 0.2, 0.3), 0.6)
    msg = mav.attitude_target_encode(0, fields.type_mask, list(fields.q_wxyz),
                                     *fields.body_rates_frd, fields.thrust)
    echo = encode.echo_from_attitude_target(_roundtrip(msg, mav)[1])
    assert _same_rotation(echo.orientation_xyzw, q_ros, atol=1e-6)
    assert echo.body_rates_flu == pytest.approx((0.1, 0.2, 0.3), abs=1e-6)
    assert echo.thrust == pytest.approx(0.6) and echo.type_mask == 0
    rates_only = mav.attitude_target_encode(0, 128, [0.0] * 4, 0.0, 0.0, 0.0, 0.5)
    assert encode.echo_from_attitude_target(_roundtrip(rates_only, mav)[1]).orientation_xyzw \
        is None


# ----- the encoded message -----------------------------------------------------------------

def test_set_attitude_target_decodes_with_valid_crc_and_right_fields():
    mav = _mav(system=1, component=191)
    q_ros = _ros_q_from_rpy(0.1, -0.2, 0.3)
    fields = encode.attitude_target_fields('attitude_rates', q_ros, (0.4, 0.5, -0.6), 0.55)
    msg = encode.set_attitude_target_message(mav, fields, 123456, 1, 1)
    data, parsed = _roundtrip(msg, mav)
    assert data[0] == mavlink.PROTOCOL_MARKER_V2
    assert parsed.get_type() == 'SET_ATTITUDE_TARGET' and parsed.get_msgId() == 82
    assert (parsed.get_srcSystem(), parsed.get_srcComponent()) == (1, 191)
    assert (parsed.target_system, parsed.target_component) == (1, 1)
    assert parsed.time_boot_ms == 123456 and parsed.type_mask == 0
    # the wire quaternion against the independent T R F conversion, to float32 rounding
    assert np.allclose(parsed.q, _expected_mavlink_q(q_ros), atol=1e-7)
    assert np.allclose([parsed.body_roll_rate, parsed.body_pitch_rate, parsed.body_yaw_rate],
                       (0.4, -0.5, 0.6), atol=1e-6)
    assert parsed.thrust == pytest.approx(0.55)
    crc = x25crc(data[1:-2])
    crc.accumulate(bytes([mavlink.MAVLink_set_attitude_target_message.crc_extra]))
    assert int.from_bytes(data[-2:], 'little') == crc.crc == parsed.get_crc()


def test_corrupted_frame_fails_crc():
    mav = _mav()
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0), thrust=0.5)
    data = bytearray(encode.set_attitude_target_message(mav, fields, 0, 1, 1).pack(mav))
    data[15] ^= 0xFF
    with pytest.raises(mavlink.MAVError, match='CRC'):
        mavlink.MAVLink(None).parse_buffer(data)


def test_time_boot_ms_wraps_to_uint32():
    mav = _mav()
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0), thrust=0.5)
    msg = encode.set_attitude_target_message(mav, fields, 2 ** 32 + 5, 1, 1)
    assert _roundtrip(msg, mav)[1].time_boot_ms == 5


def test_rates_mode_sends_identity_quaternion_and_attitude_mode_zero_rates():
    rates_only = encode.attitude_target_fields('rates', rates_flu=(1.0, 1.0, 1.0), thrust=0.5)
    assert rates_only.q_wxyz == (1.0, 0.0, 0.0, 0.0) and rates_only.type_mask == 128
    attitude_only = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0), thrust=0.5)
    assert attitude_only.body_rates_frd == (0.0, 0.0, 0.0) and attitude_only.type_mask == 7


# ----- thrust and non-finite input ---------------------------------------------------------

@pytest.mark.parametrize('raw, scaling, expected, clamped', [
    (0.4, 1.0, 0.4, False), (0.4, 2.0, 0.8, False), (1.5, 1.0, 1.0, True),
    (-0.2, 1.0, 0.0, True), (0.7, 2.0, 1.0, True), (1.0, 0.0, 0.0, False)])
def test_thrust_scaled_and_clamped(raw, scaling, expected, clamped):
    assert encode.scale_thrust(raw, scaling) == (pytest.approx(expected), clamped)


@pytest.mark.parametrize('raw, scaling', [(math.nan, 1.0), (math.inf, 1.0), (0.5, math.inf)])
def test_non_finite_thrust_refused(raw, scaling):
    with pytest.raises(ValueError, match='not finite'):
        encode.scale_thrust(raw, scaling)


@pytest.mark.parametrize('kwargs', [
    {'mask_mode': 'attitude', 'q_ros_xyzw': (math.nan, 0.0, 0.0, 1.0)},
    {'mask_mode': 'attitude', 'q_ros_xyzw': (0.0, 0.0, 0.0, 0.0)},
    {'mask_mode': 'attitude', 'q_ros_xyzw': (0.0, 0.0, 0.0, 2.0)},
    {'mask_mode': 'attitude', 'q_ros_xyzw': None},
    {'mask_mode': 'rates', 'rates_flu': (0.0, math.inf, 0.0)},
    {'mask_mode': 'rates', 'rates_flu': (0.0, 1e39, 0.0)},  # finite, but not as a float32
    {'mask_mode': 'rates', 'rates_flu': None},
    {'mask_mode': 'attitude_rates', 'q_ros_xyzw': (0.0, 0.0, 0.0, 1.0),
     'rates_flu': (math.nan, 0.0, 0.0)},
    {'mask_mode': 'attitude', 'q_ros_xyzw': (0.0, 0.0, 0.0, 1.0), 'thrust': math.nan},
    {'mask_mode': 'attitude', 'q_ros_xyzw': (0.0, 0.0, 0.0, 1.0), 'thrust': 1.5},
    {'mask_mode': 'attitude', 'q_ros_xyzw': (0.0, 0.0, 0.0, 1.0), 'thrust': -0.1},
])
def test_nothing_non_finite_or_invalid_is_encoded(kwargs):
    with pytest.raises((ValueError, TypeError)):
        encode.attitude_target_fields(**kwargs)


@pytest.mark.parametrize('thrust', [0.0, 1.0])
def test_thrust_bounds_are_inclusive(thrust):
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0), thrust=thrust)
    assert fields.thrust == thrust


def test_slightly_non_unit_quaternion_is_normalized():
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.005), thrust=0.5)
    assert math.isclose(np.linalg.norm(fields.q_wxyz), 1.0, abs_tol=1e-12)


# ----- heartbeat and stream requests -------------------------------------------------------

def test_heartbeat_is_an_onboard_controller():
    mav = _mav(1, 191)
    _, parsed = _roundtrip(encode.heartbeat_message(mav), mav)
    assert parsed.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER == 18
    assert parsed.autopilot == mavlink.MAV_AUTOPILOT_INVALID == 8
    # no mode claimed: an onboard controller has neither base nor custom mode
    assert (parsed.base_mode, parsed.custom_mode) == (0, 0)
    assert parsed.system_status == mavlink.MAV_STATE_ACTIVE


def test_message_interval_command():
    mav = _mav()
    msg = encode.message_interval_command(mav, 1, 1, 31, 50.0, confirmation=2)
    _, parsed = _roundtrip(msg, mav)
    assert parsed.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL == 511
    assert (parsed.target_system, parsed.target_component, parsed.confirmation) == (1, 1, 2)
    assert parsed.param1 == 31 and parsed.param2 == pytest.approx(20000.0)
    # param3-6 unused, param7 0: the response goes where the flight stack sends it by default
    assert (parsed.param3, parsed.param4, parsed.param5, parsed.param6, parsed.param7) \
        == (0.0, 0.0, 0.0, 0.0, 0.0)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            encode.message_interval_command(mav, 1, 1, 31, bad)


@pytest.mark.parametrize('rate_hz, interval_us', [(1.0, 1e6), (3.0, 333333.0), (250.0, 4000.0)])
def test_message_interval_is_one_second_over_the_rate(rate_hz, interval_us):
    mav = _mav()
    _, parsed = _roundtrip(encode.message_interval_command(mav, 1, 1, 31, rate_hz), mav)
    assert parsed.param2 == interval_us
    assert parsed.confirmation == 0  # the first request of a stream


@pytest.mark.parametrize('confirmation, sent', [(0, 0), (254, 254), (255, 255), (300, 255)])
def test_confirmation_counter_saturates_at_255(confirmation, sent):
    mav = _mav()
    msg = encode.message_interval_command(mav, 1, 1, 31, 50.0, confirmation=confirmation)
    assert _roundtrip(msg, mav)[1].confirmation == sent


def test_decoded_values_are_immutable():
    fields = encode.attitude_target_fields('attitude', (0.0, 0.0, 0.0, 1.0))
    assert fields.thrust == 0.5  # the default thrust: hover of the default thrust_scaling
    mav = _mav()
    report = mav.attitude_quaternion_encode(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    reading = encode.imu_from_attitude_quaternion(_roundtrip(report, mav)[1])
    target = mav.attitude_target_encode(0, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5)
    echo = encode.echo_from_attitude_target(_roundtrip(target, mav)[1])
    for value, name in ((fields, 'thrust'), (reading, 'orientation_xyzw'), (echo, 'thrust')):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(value, name, None)
