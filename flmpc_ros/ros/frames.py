"""
All frame conversions of the package, in one module.

- ROS topics (REP 103): world ENU, body FLU; quaternions (x, y, z, w); roll-pitch-yaw
  of the ENU/FLU attitude (``Rotation.as_euler('ZYX')`` reversed), as tf2 does.
- The core (paper): world NED, body FRD, Z-Y-X Euler (phi, theta, psi).
- MAVLink: NED/FRD, quaternions ordered (w, x, y, z).

R_ned_frd = T · R_enu_flu · F, with T = NED<-ENU (swap x/y, flip z) and F = FLU<-FRD
(flip y and z); both are their own inverses. A level vehicle facing north has ROS yaw
+90 deg and NED yaw 0. Body vectors (rates, torques) go FLU <-> FRD as (x, -y, -z).

The controller's hot path (a state in, an attitude target out, at up to 250 Hz) uses
closed forms on plain floats: scipy's Rotation pays its array-API dispatch on every call,
a large share of a control step (docs/performance.md). The quaternion frame change is the
fixed linear map ``ATTITUDE_FRAME_MAP`` (quat(T R F) = M quat(R), as quaternion products
are bilinear), computed once from scipy's own composition; quaternion -> Euler is
``model.quaternion_to_euler`` (exact at pitch +-90 deg, where roll is 0 and yaw carries
the combined angle). The tests check every function against hand-written rotation matrices.
"""

import math

from flmpc_ros.core.model import (
    euler_quaternion, euler_to_rotation, quaternion_to_euler, rotation_to_euler)
import numpy as np
from scipy.spatial.transform import Rotation

NED_FROM_ENU = Rotation.from_matrix([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_FROM_FRD = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
BODY_FLIP = np.array([1.0, -1.0, -1.0])
QUATERNION_NORM_TOLERANCE = 0.01


def _quaternion_frame_map(left: Rotation, right: Rotation) -> np.ndarray:
    """Return M with quat(left * R * right) = M @ quat(R) (x, y, z, w) for every R."""
    return np.column_stack([(left * Rotation.from_quat(basis) * right).as_quat()
                            for basis in np.eye(4)])


# T and F are involutions, so the same map takes ROS -> core and core -> ROS
ATTITUDE_FRAME_MAP = _quaternion_frame_map(NED_FROM_ENU, FLU_FROM_FRD)
_MAP_ROWS = tuple(tuple(float(v) for v in row) for row in ATTITUDE_FRAME_MAP)


def checked_quaternion_xyzw(q) -> np.ndarray:
    """Normalise a finite, unit (within 1 %) quaternion (x, y, z, w); else raise ValueError."""
    return np.array(_checked_quaternion_floats(q))


def _checked_quaternion_floats(q) -> list:
    """``checked_quaternion_xyzw`` as a list of floats (the hot path's form)."""
    values = _checked_floats(q, 'quaternion', 4)
    norm = math.sqrt(sum(v * v for v in values))
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise ValueError(f'quaternion norm {norm:.6g} is not 1 (zero or non-unit quaternion)')
    return [v / norm for v in values]


def _change_attitude_frame(q_xyzw) -> list:
    """ROS <-> core quaternion (x, y, z, w): the fixed linear map of ATTITUDE_FRAME_MAP."""
    return [a * q_xyzw[0] + b * q_xyzw[1] + c * q_xyzw[2] + d * q_xyzw[3]
            for a, b, c, d in _MAP_ROWS]


def checked_vector(v, what: str) -> np.ndarray:
    """Three finite numbers, else ValueError naming ``what``."""
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f'{what} must be 3 finite numbers, got {v.tolist()}')
    return v


def _checked_floats(v, what: str, size: int = 3) -> list:
    """``size`` finite numbers as a list of floats (the hot path's form), else ValueError."""
    try:
        values = [float(a) for a in v]
    except (TypeError, ValueError):
        values = np.asarray(v, dtype=float).reshape(-1).tolist()
    if len(values) != size or not all(math.isfinite(a) for a in values):
        raise ValueError(f'{what} must be {size} finite numbers, got {values}')
    return values


def ros_to_core_rotation(rotation_enu_flu: Rotation) -> Rotation:
    """ENU/FLU attitude -> NED/FRD attitude."""
    return NED_FROM_ENU * rotation_enu_flu * FLU_FROM_FRD


def core_to_ros_rotation(rotation_ned_frd: Rotation) -> Rotation:
    """NED/FRD attitude -> ENU/FLU attitude (the same map: T and F are involutions)."""
    return NED_FROM_ENU * rotation_ned_frd * FLU_FROM_FRD


def body_flu_to_frd(vector) -> np.ndarray:
    """Map a body vector (rate, torque) FLU -> FRD; its own inverse."""
    return np.asarray(vector, dtype=float) * BODY_FLIP


body_frd_to_flu = body_flu_to_frd


def ros_quaternion_to_core_euler(q_xyzw) -> np.ndarray:
    """ROS orientation (ENU/FLU, x y z w) -> core (phi, theta, psi) NED/FRD."""
    return np.array(quaternion_to_euler(
        _change_attitude_frame(_checked_quaternion_floats(q_xyzw))))


def core_euler_to_ros_quaternion(euler) -> np.ndarray:
    """Core (phi, theta, psi) NED/FRD -> ROS orientation ENU/FLU (x, y, z, w)."""
    euler = [float(v) for v in euler]
    return np.array(_change_attitude_frame(euler_quaternion(euler[0], euler[1], euler[2])))


def ros_rpy_to_core_euler(rpy) -> np.ndarray:
    """REP 103 roll, pitch, yaw (ENU/FLU) -> core Z-Y-X Euler (NED/FRD)."""
    rpy = checked_vector(rpy, 'roll/pitch/yaw')
    return rotation_to_euler(ros_to_core_rotation(euler_to_rotation(rpy)))


def core_euler_to_ros_rpy(euler) -> np.ndarray:
    """Core Z-Y-X Euler (NED/FRD) -> REP 103 roll, pitch, yaw (ENU/FLU)."""
    return rotation_to_euler(core_to_ros_rotation(euler_to_rotation(euler)))


def ros_imu_to_core_state(q_xyzw, angular_velocity_flu) -> np.ndarray:
    """ROS orientation + body rates (FLU) -> core state (phi, theta, psi, p, q, r)."""
    euler = quaternion_to_euler(_change_attitude_frame(_checked_quaternion_floats(q_xyzw)))
    rates = _checked_floats(angular_velocity_flu, 'angular velocity')
    return np.array(euler + [rates[0], -rates[1], -rates[2]])


def core_state_to_ros_imu(state):
    """Core state -> (ROS quaternion x y z w, body rates FLU)."""
    state = np.asarray(state, dtype=float)
    return core_euler_to_ros_quaternion(state[0:3]), body_frd_to_flu(state[3:6])


def _mavlink_order(rotation: Rotation) -> np.ndarray:
    """(w, x, y, z), unit norm, w >= 0 (q and -q are the same attitude)."""
    x, y, z, w = rotation.as_quat()
    q = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    return -q if q[0] < 0 else q


def core_euler_to_mavlink_quaternion(euler) -> np.ndarray:
    """Core Z-Y-X Euler (NED/FRD) -> MAVLink quaternion (w, x, y, z)."""
    return _mavlink_order(euler_to_rotation(euler))


def ros_quaternion_to_mavlink(q_xyzw) -> np.ndarray:
    """ROS orientation (ENU/FLU, x y z w) -> MAVLink attitude (NED/FRD, w x y z)."""
    return _mavlink_order(
        ros_to_core_rotation(Rotation.from_quat(checked_quaternion_xyzw(q_xyzw))))


def mavlink_quaternion_to_ros(q_wxyz) -> np.ndarray:
    """Convert a MAVLink attitude (NED/FRD, w x y z) to a ROS orientation (ENU/FLU, x y z w)."""
    q_wxyz = np.asarray(q_wxyz, dtype=float).reshape(-1)
    q_xyzw = checked_quaternion_xyzw(np.r_[q_wxyz[1:4], q_wxyz[0]] if q_wxyz.shape == (4,)
                                     else q_wxyz)
    return core_to_ros_rotation(Rotation.from_quat(q_xyzw)).as_quat()


def mavlink_quaternion_to_core_euler(q_wxyz) -> np.ndarray:
    """MAVLink/PX4 attitude (NED/FRD, w x y z; PX4 ULog q) -> core Z-Y-X Euler (NED/FRD)."""
    w, x, y, z = _checked_quaternion_floats(q_wxyz)
    return np.array(quaternion_to_euler([x, y, z, w]))


def px4_quaternion_to_ros(q_wxyz) -> np.ndarray:
    """PX4/MAVLink attitude (NED/FRD, w x y z) -> ROS orientation (x y z w): the closed form."""
    w, x, y, z = _checked_quaternion_floats(q_wxyz)
    return np.array(_change_attitude_frame([x, y, z, w]))
