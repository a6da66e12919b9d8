"""
Every conversion of flmpc_ros.ros.frames, both ways, against hand-written references.

The references are rotation matrices written out from the definitions:
REP 103 (world ENU: x east, y north, z up; body FLU: x forward, y left, z up)
and the aerospace convention of the core and MAVLink (world NED: x north,
y east, z down; body FRD: x forward, y right, z down), with Z-Y-X Euler angles
R = Rz(yaw) Ry(pitch) Rx(roll) mapping body to world coordinates. scipy is
used only to cross-check these hand-written matrices.
"""

import math

from flmpc_ros.ros import frames
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

# v_ned = NED_FROM_ENU @ v_enu: north is ENU y, east is ENU x, down is -ENU z
NED_FROM_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# v_flu = FLU_FROM_FRD @ v_frd: forward stays, right is -left, down is -up
FLU_FROM_FRD = np.diag([1.0, -1.0, -1.0])
TOL = 1e-9

RNG = np.random.default_rng(20240607)
RANDOM_EULER = [np.array([RNG.uniform(-math.pi, math.pi), RNG.uniform(-1.4, 1.4),
                          RNG.uniform(-math.pi, math.pi)]) for _ in range(25)]
RANDOM_QUATERNIONS = [q / np.linalg.norm(q) for q in RNG.normal(size=(25, 4))]


# ----- hand-written references ---------------------------------------------------------------


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zyx_matrix(euler):
    """Return the body-to-world matrix of Z-Y-X Euler angles (roll, pitch, yaw)."""
    roll, pitch, yaw = euler
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def quaternion_matrix(x, y, z, w):
    """Return the body-to-world matrix of a unit quaternion (Hamilton convention)."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def mavlink_matrix(q_wxyz):
    w, x, y, z = q_wxyz
    return quaternion_matrix(x, y, z, w)


def ned_frd_from_enu_flu(r_enu_flu):
    """Change both frames of an attitude: v_ned = T R_enu_flu F v_frd."""
    return NED_FROM_ENU @ r_enu_flu @ FLU_FROM_FRD


def enu_flu_from_ned_frd(r_ned_frd):
    """Undo the change of frames: R_enu_flu = T^-1 R_ned_frd F^-1."""
    return NED_FROM_ENU.T @ r_ned_frd @ FLU_FROM_FRD.T


def euler_of_matrix(r):
    """Return Z-Y-X (roll, pitch, yaw) of a body-to-world matrix (pitch not +-90 deg)."""
    return np.array([math.atan2(r[2, 1], r[2, 2]), -math.asin(r[2, 0]),
                     math.atan2(r[1, 0], r[0, 0])])


def assert_angles_close(actual, expected, atol=TOL):
    difference = (np.asarray(actual) - np.asarray(expected) + math.pi) % (2 * math.pi) - math.pi
    assert np.all(np.abs(difference) <= atol), (actual, expected)


def assert_same_attitude(q_a, q_b, atol=TOL):
    """Assert two quaternions are the same attitude (q and -q are)."""
    q_a, q_b = np.asarray(q_a), np.asarray(q_b)
    assert min(np.max(np.abs(q_a - q_b)), np.max(np.abs(q_a + q_b))) <= atol, (q_a, q_b)


# ----- the references themselves -------------------------------------------------------------


@pytest.mark.parametrize('euler', RANDOM_EULER[:5])
def test_hand_written_matrices_agree_with_scipy(euler):
    roll, pitch, yaw = euler
    expected = Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_matrix()
    np.testing.assert_allclose(zyx_matrix(euler), expected, atol=TOL)
    q = Rotation.from_euler('ZYX', [yaw, pitch, roll]).as_quat()
    np.testing.assert_allclose(quaternion_matrix(*q), expected, atol=TOL)
    np.testing.assert_allclose(euler_of_matrix(expected), euler, atol=1e-7)


def test_frame_changes_follow_the_axis_definitions():
    north_enu, east_enu, up_enu = np.eye(3)[1], np.eye(3)[0], np.eye(3)[2]
    np.testing.assert_array_equal(NED_FROM_ENU @ north_enu, [1, 0, 0])
    np.testing.assert_array_equal(NED_FROM_ENU @ east_enu, [0, 1, 0])
    np.testing.assert_array_equal(NED_FROM_ENU @ up_enu, [0, 0, -1])
    right_frd, down_frd = np.eye(3)[1], np.eye(3)[2]
    np.testing.assert_array_equal(FLU_FROM_FRD @ right_frd, [0, -1, 0])  # right = -left
    np.testing.assert_array_equal(FLU_FROM_FRD @ down_frd, [0, 0, -1])
    np.testing.assert_allclose(frames.NED_FROM_ENU.as_matrix(), NED_FROM_ENU, atol=TOL)
    np.testing.assert_allclose(frames.FLU_FROM_FRD.as_matrix(), FLU_FROM_FRD, atol=TOL)


# ----- named poses ---------------------------------------------------------------------------


def test_level_facing_north_is_mavlink_identity():
    q_north = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))  # ROS yaw +90 deg
    np.testing.assert_allclose(frames.ros_quaternion_to_mavlink(q_north), [1, 0, 0, 0],
                               atol=TOL)
    np.testing.assert_allclose(frames.ros_quaternion_to_core_euler(q_north), [0, 0, 0],
                               atol=TOL)
    assert_same_attitude(frames.mavlink_quaternion_to_ros((1.0, 0.0, 0.0, 0.0)), q_north)
    assert_same_attitude(frames.core_euler_to_ros_quaternion((0.0, 0.0, 0.0)), q_north)
    np.testing.assert_allclose(frames.core_euler_to_mavlink_quaternion((0.0, 0.0, 0.0)),
                               [1, 0, 0, 0], atol=TOL)
    np.testing.assert_allclose(frames.ros_rpy_to_core_euler((0.0, 0.0, math.pi / 2)),
                               [0, 0, 0], atol=TOL)


def test_ros_yaw_zero_faces_east_which_is_ned_yaw_plus_90():
    q_east = (0.0, 0.0, 0.0, 1.0)
    np.testing.assert_allclose(frames.ros_quaternion_to_core_euler(q_east),
                               [0, 0, math.pi / 2], atol=TOL)
    np.testing.assert_allclose(frames.ros_rpy_to_core_euler((0.0, 0.0, 0.0)),
                               [0, 0, math.pi / 2], atol=TOL)
    np.testing.assert_allclose(frames.core_euler_to_ros_rpy((0.0, 0.0, math.pi / 2)),
                               [0, 0, 0], atol=TOL)
    assert_same_attitude(frames.core_euler_to_ros_quaternion((0.0, 0.0, math.pi / 2)), q_east)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(frames.ros_quaternion_to_mavlink(q_east), [half, 0, 0, half],
                               atol=TOL)


def test_roll_keeps_its_sign_and_pitch_flips():
    # right wing down is positive roll in both conventions; REP 103 positive pitch is
    # nose down, NED positive pitch is nose up
    np.testing.assert_allclose(frames.ros_rpy_to_core_euler((0.2, 0.0, 0.0)),
                               [0.2, 0.0, math.pi / 2], atol=TOL)
    np.testing.assert_allclose(frames.ros_rpy_to_core_euler((0.0, 0.2, 0.0)),
                               [0.0, -0.2, math.pi / 2], atol=TOL)
    np.testing.assert_allclose(frames.ros_rpy_to_core_euler((0.0, 0.0, 0.3)),
                               [0.0, 0.0, math.pi / 2 - 0.3], atol=TOL)


# ----- every conversion against the references, both ways ------------------------------------


@pytest.mark.parametrize('q', RANDOM_QUATERNIONS)
def test_ros_quaternion_to_core_euler_and_back(q):
    euler = frames.ros_quaternion_to_core_euler(q)
    np.testing.assert_allclose(zyx_matrix(euler), ned_frd_from_enu_flu(quaternion_matrix(*q)),
                               atol=1e-9)
    assert -math.pi < euler[2] <= math.pi and abs(euler[1]) <= math.pi / 2
    q_back = frames.core_euler_to_ros_quaternion(euler)
    np.testing.assert_allclose(quaternion_matrix(*q_back),
                               enu_flu_from_ned_frd(zyx_matrix(euler)), atol=1e-9)
    assert_same_attitude(q_back, q, atol=1e-9)


@pytest.mark.parametrize('euler', RANDOM_EULER)
def test_core_euler_to_ros_quaternion_and_back(euler):
    q = frames.core_euler_to_ros_quaternion(euler)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=TOL)
    np.testing.assert_allclose(quaternion_matrix(*q), enu_flu_from_ned_frd(zyx_matrix(euler)),
                               atol=TOL)
    assert_angles_close(frames.ros_quaternion_to_core_euler(q), euler, atol=1e-9)


@pytest.mark.parametrize('rpy', RANDOM_EULER)
def test_ros_rpy_to_core_euler_and_back(rpy):
    euler = frames.ros_rpy_to_core_euler(rpy)
    expected = ned_frd_from_enu_flu(zyx_matrix(rpy))
    np.testing.assert_allclose(zyx_matrix(euler), expected, atol=TOL)
    if abs(expected[2, 0]) < 0.99:  # the angles are unique away from gimbal lock
        assert_angles_close(euler, euler_of_matrix(expected), atol=1e-9)
    assert_angles_close(frames.core_euler_to_ros_rpy(euler), rpy, atol=1e-9)


@pytest.mark.parametrize('euler', RANDOM_EULER)
def test_core_euler_to_ros_rpy_and_back(euler):
    rpy = frames.core_euler_to_ros_rpy(euler)
    expected = enu_flu_from_ned_frd(zyx_matrix(euler))
    np.testing.assert_allclose(zyx_matrix(rpy), expected, atol=TOL)
    assert_angles_close(frames.ros_rpy_to_core_euler(rpy), euler, atol=1e-9)


@pytest.mark.parametrize('euler', RANDOM_EULER)
def test_euler_rotation_helpers_and_frame_maps(euler):
    rotation = frames.euler_to_rotation(euler)
    np.testing.assert_allclose(rotation.as_matrix(), zyx_matrix(euler), atol=TOL)
    assert_angles_close(frames.rotation_to_euler(rotation), euler, atol=1e-9)
    ros = frames.core_to_ros_rotation(rotation)
    np.testing.assert_allclose(ros.as_matrix(), enu_flu_from_ned_frd(zyx_matrix(euler)),
                               atol=TOL)
    np.testing.assert_allclose(frames.ros_to_core_rotation(ros).as_matrix(), zyx_matrix(euler),
                               atol=TOL)


@pytest.mark.parametrize('euler', RANDOM_EULER)
def test_core_euler_to_mavlink_quaternion(euler):
    q = frames.core_euler_to_mavlink_quaternion(euler)
    np.testing.assert_allclose(mavlink_matrix(q), zyx_matrix(euler), atol=TOL)
    assert q[0] >= 0.0
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=TOL)


@pytest.mark.parametrize('q', RANDOM_QUATERNIONS)
def test_ros_quaternion_to_mavlink_and_back(q):
    q_mav = frames.ros_quaternion_to_mavlink(q)
    np.testing.assert_allclose(mavlink_matrix(q_mav), ned_frd_from_enu_flu(quaternion_matrix(*q)),
                               atol=TOL)
    assert q_mav[0] >= 0.0
    q_ros = frames.mavlink_quaternion_to_ros(q_mav)
    np.testing.assert_allclose(quaternion_matrix(*q_ros),
                               enu_flu_from_ned_frd(mavlink_matrix(q_mav)), atol=TOL)
    assert_same_attitude(q_ros, q)


@pytest.mark.parametrize('q_mav', RANDOM_QUATERNIONS)
def test_mavlink_quaternion_to_ros_and_back(q_mav):
    q_ros = frames.mavlink_quaternion_to_ros(q_mav)
    np.testing.assert_allclose(quaternion_matrix(*q_ros),
                               enu_flu_from_ned_frd(mavlink_matrix(q_mav)), atol=TOL)
    assert_same_attitude(frames.ros_quaternion_to_mavlink(q_ros), q_mav)


def test_body_vectors_flu_to_frd_flip_y_and_z():
    v = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(frames.body_flu_to_frd(v), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(frames.body_frd_to_flu(v), [1.0, -2.0, -3.0])
    np.testing.assert_array_equal(frames.body_flu_to_frd(v), FLU_FROM_FRD.T @ v)
    np.testing.assert_array_equal(frames.body_frd_to_flu(frames.body_flu_to_frd(v)), v)


@pytest.mark.parametrize('index', range(10))
def test_imu_state_round_trip(index):
    q, rates_flu = RANDOM_QUATERNIONS[index], RNG.normal(size=3)
    state = frames.ros_imu_to_core_state(q, rates_flu)
    assert state.shape == (6,)
    np.testing.assert_allclose(zyx_matrix(state[:3]),
                               ned_frd_from_enu_flu(quaternion_matrix(*q)), atol=TOL)
    np.testing.assert_allclose(state[3:], FLU_FROM_FRD.T @ rates_flu, atol=TOL)
    q_back, rates_back = frames.core_state_to_ros_imu(state)
    assert_same_attitude(q_back, q, atol=1e-9)
    np.testing.assert_allclose(rates_back, rates_flu, atol=TOL)


def test_rates_transform_like_the_attitude():
    # a body rate about FLU z (yaw left) is a rate about FRD -z: ROS yaw grows, NED yaw falls
    dt, yaw_rate_flu = 1e-6, 0.5
    q0 = frames.core_euler_to_ros_quaternion((0.0, 0.0, 0.3))
    state = frames.ros_imu_to_core_state(q0, (0.0, 0.0, yaw_rate_flu))
    r_next = quaternion_matrix(*q0) @ rot_z(yaw_rate_flu * dt)
    yaw_next = euler_of_matrix(ned_frd_from_enu_flu(r_next))[2]
    np.testing.assert_allclose((yaw_next - 0.3) / dt, state[5], rtol=1e-5)


# ----- invalid input -------------------------------------------------------------------------

BAD_QUATERNIONS = {
    'zero': (0.0, 0.0, 0.0, 0.0),
    'non-unit': (0.0, 0.0, 0.0, 2.0),
    'slightly non-unit': (0.0, 0.0, 0.0, 1.02),
    'nan': (math.nan, 0.0, 0.0, 1.0),
    'inf': (0.0, math.inf, 0.0, 1.0),
    'three entries': (0.0, 0.0, 1.0),
    'five entries': (0.0, 0.0, 0.0, 1.0, 0.0),
}
QUATERNION_INPUTS = {
    'checked_quaternion_xyzw': frames.checked_quaternion_xyzw,
    'ros_quaternion_to_core_euler': frames.ros_quaternion_to_core_euler,
    'ros_quaternion_to_mavlink': frames.ros_quaternion_to_mavlink,
    'mavlink_quaternion_to_ros': frames.mavlink_quaternion_to_ros,
    'ros_imu_to_core_state': lambda q: frames.ros_imu_to_core_state(q, (0.0, 0.0, 0.0)),
}


@pytest.mark.parametrize('function', sorted(QUATERNION_INPUTS))
@pytest.mark.parametrize('bad', sorted(BAD_QUATERNIONS))
def test_bad_quaternion_raises_value_error(function, bad):
    with pytest.raises(ValueError):
        QUATERNION_INPUTS[function](BAD_QUATERNIONS[bad])


@pytest.mark.parametrize('bad', [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0)])
def test_bad_vectors_raise_value_error(bad):
    with pytest.raises(ValueError):
        frames.ros_imu_to_core_state((0.0, 0.0, 0.0, 1.0), bad)
    with pytest.raises(ValueError):
        frames.ros_rpy_to_core_euler(bad)
    with pytest.raises(ValueError):
        frames.checked_vector(bad, 'test vector')


def test_numbers_in_a_nested_array_are_taken_as_a_flat_vector():
    # a (1, 4) quaternion or (1, 3) rates, as numpy code may hand them over
    q = np.array([[0.0, 0.0, math.sin(0.2), math.cos(0.2)]])
    state = frames.ros_imu_to_core_state(q, np.array([[0.1, 0.2, 0.3]]))
    np.testing.assert_allclose(state, frames.ros_imu_to_core_state(q[0], (0.1, 0.2, 0.3)),
                               atol=TOL)
    np.testing.assert_allclose(state[3:], [0.1, -0.2, -0.3], atol=TOL)


def test_nearly_unit_quaternion_is_normalised():
    q = frames.checked_quaternion_xyzw((0.0, 0.0, 0.0, 1.005))
    np.testing.assert_allclose(q, [0.0, 0.0, 0.0, 1.0], atol=TOL)
    np.testing.assert_allclose(frames.ros_quaternion_to_core_euler((0.0, 0.0, 0.0, 1.005)),
                               [0.0, 0.0, math.pi / 2], atol=TOL)


# ----- gimbal lock (pitch +-90 deg) ----------------------------------------------------------
# Roll and yaw are not separable at pitch +-90 deg: the conversions return roll 0 and the
# combined angle in yaw. Compared as rotation matrices, which are unique, not as angles.

GIMBAL_LOCK_EULER = [
    pytest.param(np.array([roll, sign * (math.pi / 2 - offset), yaw]),
                 id=f'roll{roll:+}-pitch{sign * 90:+.0f}deg-less{offset:g}rad-yaw{yaw:+}')
    for sign in (1.0, -1.0)
    for offset in (0.0, 1e-12, 1e-6)
    for roll, yaw in ((0.3, 1.0), (0.0, 0.5), (-2.9, 3.1), (1.7, -2.2))]


@pytest.mark.parametrize('euler', GIMBAL_LOCK_EULER)
def test_core_euler_through_ros_quaternion_keeps_the_attitude_at_gimbal_lock(euler):
    q = frames.core_euler_to_ros_quaternion(euler)
    euler_back = frames.ros_quaternion_to_core_euler(q)
    np.testing.assert_allclose(zyx_matrix(euler_back), zyx_matrix(euler), atol=1e-9)
    state = frames.ros_imu_to_core_state(q, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(zyx_matrix(state[:3]), zyx_matrix(euler), atol=1e-9)


@pytest.mark.parametrize('euler', GIMBAL_LOCK_EULER)
def test_ros_rpy_keeps_the_attitude_at_gimbal_lock(euler):
    # as REP 103 roll/pitch/yaw: ENU/FLU pitch +-90 deg is also NED/FRD pitch -+90 deg
    core = frames.ros_rpy_to_core_euler(euler)
    np.testing.assert_allclose(zyx_matrix(core), ned_frd_from_enu_flu(zyx_matrix(euler)),
                               atol=1e-9)
    rpy = frames.core_euler_to_ros_rpy(euler)
    np.testing.assert_allclose(zyx_matrix(rpy), enu_flu_from_ned_frd(zyx_matrix(euler)),
                               atol=1e-9)
    np.testing.assert_allclose(zyx_matrix(frames.rotation_to_euler(
        frames.euler_to_rotation(euler))), zyx_matrix(euler), atol=1e-9)


@pytest.mark.parametrize('euler', GIMBAL_LOCK_EULER)
def test_mavlink_quaternion_keeps_the_attitude_at_gimbal_lock(euler):
    q_mav = frames.core_euler_to_mavlink_quaternion(euler)
    np.testing.assert_allclose(mavlink_matrix(q_mav), zyx_matrix(euler), atol=1e-9)
    np.testing.assert_allclose(zyx_matrix(frames.mavlink_quaternion_to_core_euler(q_mav)),
                               zyx_matrix(euler), atol=1e-9)
    q_ros = frames.mavlink_quaternion_to_ros(q_mav)
    np.testing.assert_allclose(zyx_matrix(frames.ros_quaternion_to_core_euler(q_ros)),
                               zyx_matrix(euler), atol=1e-9)
    np.testing.assert_allclose(mavlink_matrix(frames.ros_quaternion_to_mavlink(q_ros)),
                               zyx_matrix(euler), atol=1e-9)


@pytest.mark.parametrize('sign', [1.0, -1.0])
@pytest.mark.parametrize('roll, yaw', [(0.3, 1.0), (0.0, 0.5), (-2.9, 3.1)])
def test_exact_gimbal_lock_gives_roll_zero_and_the_combined_yaw(sign, roll, yaw):
    # Rz(yaw) Ry(+-90) Rx(roll) = Rz(yaw -+ roll) Ry(+-90): yaw carries yaw - roll at +90 deg
    # and yaw + roll at -90 deg
    euler = (roll, sign * math.pi / 2, yaw)
    combined = yaw - sign * roll
    expected = (0.0, sign * math.pi / 2, combined)
    np.testing.assert_allclose(zyx_matrix(expected), zyx_matrix(euler), atol=1e-12)
    for extracted in (frames.ros_quaternion_to_core_euler(
                          frames.core_euler_to_ros_quaternion(euler)),
                      frames.rotation_to_euler(frames.euler_to_rotation(euler))):
        assert abs(extracted[0]) <= 1e-12
        assert abs(extracted[1] - sign * math.pi / 2) <= 1e-12
        assert_angles_close(extracted[2], combined, atol=1e-9)
