"""
Pure MAVLink <-> ROS conversions of the bridge: no sockets, no ROS, no state.

Sending: the controller's next-step setpoint (ROS: ENU/FLU quaternion x y z w, FLU
body rates) becomes the fields of SET_ATTITUDE_TARGET (#82): an NED/FRD quaternion
w x y z, FRD body rates, thrust in [0, 1] and a type_mask. Every frame change goes
through ``flmpc_ros.ros.frames``. Messages are built by pymavlink's encoders, never by
hand.

type_mask rules (both autopilots):

- THROTTLE_IGNORE (64) is never set: ArduPilot rejects such a message, and recent
  PX4 no longer takes it as offboard proof of life;
- the three rate-ignore bits (1, 2, 4) are set together or not at all: ArduPilot
  rejects a partial set;
- ATTITUDE_IGNORE (128) is set when only rates are sent; the quaternion field then
  holds the identity (ArduPilot checks it only when it is not ignored).

Read-back: ATTITUDE_QUATERNION (#31), ATTITUDE (#30), HIGHRES_IMU (#105) and
ATTITUDE_TARGET (#83), all NED/FRD, become REP 103 orientation, FLU rates and FLU
specific force.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

from flmpc_ros.ros import frames
from flmpc_ros.ros.choices import MASK_MODES
from msg_bridge.setpoints import scale_thrust, THRUST_MAX, THRUST_MIN  # noqa: F401
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

ROLL_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
PITCH_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
YAW_RATE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
RATES_IGNORE = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE | YAW_RATE_IGNORE
THROTTLE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ATTITUDE_IGNORE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE

_TYPE_MASKS = {'attitude': RATES_IGNORE, 'rates': ATTITUDE_IGNORE, 'attitude_rates': 0}

IDENTITY_WXYZ = (1.0, 0.0, 0.0, 0.0)
ZERO_RATES = (0.0, 0.0, 0.0)
UINT32_MASK = 0xFFFFFFFF


def type_mask_for(mask_mode: str) -> int:
    """Return the SET_ATTITUDE_TARGET type_mask for a ``mask_mode``."""
    try:
        mask = _TYPE_MASKS[mask_mode]
    except KeyError:
        raise ValueError(f'mask_mode must be one of {MASK_MODES}, got {mask_mode!r}') from None
    check_type_mask(mask)
    return mask


def check_type_mask(mask: int) -> None:
    """Raise ValueError for a mask that PX4 or ArduPilot would not accept."""
    if mask & THROTTLE_IGNORE:
        raise ValueError('type_mask must not set THROTTLE_IGNORE (64)')
    if mask & RATES_IGNORE not in (0, RATES_IGNORE):
        raise ValueError(f'rate-ignore bits must be all set or all clear, got {mask:#04x}')
    if mask & ATTITUDE_IGNORE and mask & RATES_IGNORE:
        raise ValueError('type_mask ignores both attitude and body rates')


def uses_attitude(mask_mode: str) -> bool:
    """Say whether ``mask_mode`` sends the attitude quaternion."""
    return not type_mask_for(mask_mode) & ATTITUDE_IGNORE


def uses_rates(mask_mode: str) -> bool:
    """Say whether ``mask_mode`` sends the body rates."""
    return not type_mask_for(mask_mode) & RATES_IGNORE


@dataclass(frozen=True)
class AttitudeTargetFields:
    """The payload of one SET_ATTITUDE_TARGET, in MAVLink's frames (NED/FRD)."""

    type_mask: int
    q_wxyz: Tuple[float, float, float, float]
    body_rates_frd: Tuple[float, float, float]
    thrust: float


def attitude_target_fields(mask_mode: str, q_ros_xyzw=None, rates_flu=None,
                           thrust: float = 0.5) -> AttitudeTargetFields:
    """
    Build the SET_ATTITUDE_TARGET fields from a ROS setpoint.

    ``q_ros_xyzw`` (ENU/FLU) is needed unless mask_mode is 'rates', ``rates_flu``
    (rad/s) unless it is 'attitude'; the unused one may be None. ``thrust`` must
    already be in [0, 1]. Raises ValueError on anything non-finite, a non-unit
    quaternion or a value that does not fit a float32.
    """
    mask = type_mask_for(mask_mode)
    q_wxyz = IDENTITY_WXYZ
    if not mask & ATTITUDE_IGNORE:
        q_wxyz = tuple(float(c) for c in frames.ros_quaternion_to_mavlink(q_ros_xyzw))
    rates = ZERO_RATES
    if not mask & RATES_IGNORE:
        rates_frd = frames.body_flu_to_frd(frames.checked_vector(rates_flu, 'body rates'))
        rates = tuple(float(c) for c in rates_frd)
    thrust = float(thrust)
    if not THRUST_MIN <= thrust <= THRUST_MAX:
        raise ValueError(f'thrust must be in [0, 1], got {thrust!r}')
    fields = AttitudeTargetFields(mask, q_wxyz, rates, thrust)
    _check_float32(fields)
    return fields


def _check_float32(fields: AttitudeTargetFields) -> None:
    values = np.array(fields.q_wxyz + fields.body_rates_frd + (fields.thrust,))
    with np.errstate(over='ignore'):
        as_sent = values.astype(np.float32)
    if not np.all(np.isfinite(as_sent)):
        raise ValueError(f'setpoint does not fit a finite float32: {values.tolist()}')


def set_attitude_target_message(mav, fields: AttitudeTargetFields, time_boot_ms: int,
                                target_system: int, target_component: int):
    """Encode SET_ATTITUDE_TARGET with pymavlink's encoder of ``mav`` (a MAVLink)."""
    return mav.set_attitude_target_encode(
        int(time_boot_ms) & UINT32_MASK, target_system, target_component, fields.type_mask,
        list(fields.q_wxyz), *fields.body_rates_frd, fields.thrust)


def heartbeat_message(mav):
    """Encode the bridge's HEARTBEAT: an onboard controller, not an autopilot."""
    return mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)


def message_interval_command(mav, target_system: int, target_component: int,
                             message_id: int, rate_hz: float, confirmation: int = 0):
    """Encode COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (511) for ``message_id``."""
    if not np.isfinite(rate_hz) or rate_hz <= 0.0:
        raise ValueError(f'message rate must be a positive number, got {rate_hz!r}')
    interval_us = float(round(1e6 / rate_hz))
    return mav.command_long_encode(
        target_system, target_component, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        min(int(confirmation), 255), float(message_id), interval_us, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuReading:
    """Attitude and body rates in REP 103: ENU/FLU quaternion (x, y, z, w), FLU rad/s."""

    orientation_xyzw: np.ndarray
    angular_velocity_flu: np.ndarray


def imu_from_attitude_quaternion(msg) -> ImuReading:
    """ATTITUDE_QUATERNION (NED/FRD) -> ImuReading; ValueError if not a valid attitude."""
    q_wxyz = (msg.q1, msg.q2, msg.q3, msg.q4)
    rates_frd = frames.checked_vector((msg.rollspeed, msg.pitchspeed, msg.yawspeed),
                                      'ATTITUDE_QUATERNION rates')
    return ImuReading(frames.mavlink_quaternion_to_ros(q_wxyz),
                      frames.body_frd_to_flu(rates_frd))


def imu_from_attitude(msg) -> ImuReading:
    """ATTITUDE (Z-Y-X Euler, NED/FRD) -> ImuReading; ValueError if not finite."""
    euler = frames.checked_vector((msg.roll, msg.pitch, msg.yaw), 'ATTITUDE angles')
    rates_frd = frames.checked_vector((msg.rollspeed, msg.pitchspeed, msg.yawspeed),
                                      'ATTITUDE rates')
    return ImuReading(frames.core_euler_to_ros_quaternion(euler),
                      frames.body_frd_to_flu(rates_frd))


def acceleration_from_highres_imu(msg) -> np.ndarray:
    """HIGHRES_IMU specific force (FRD, m/s^2) -> FLU; ValueError if not finite."""
    accel_frd = frames.checked_vector((msg.xacc, msg.yacc, msg.zacc), 'HIGHRES_IMU accel')
    return frames.body_frd_to_flu(accel_frd)


@dataclass(frozen=True)
class TargetEcho:
    """ATTITUDE_TARGET as the autopilot reports it, in REP 103 frames."""

    orientation_xyzw: Optional[np.ndarray]  # None when the autopilot reports no attitude
    body_rates_flu: np.ndarray
    thrust: float
    type_mask: int


def echo_from_attitude_target(msg) -> TargetEcho:
    """ATTITUDE_TARGET (#83) -> TargetEcho; ValueError if its rates are not finite."""
    try:
        orientation = frames.mavlink_quaternion_to_ros(msg.q)
    except ValueError:
        orientation = None
    rates = frames.body_frd_to_flu(frames.checked_vector(
        (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), 'ATTITUDE_TARGET rates'))
    return TargetEcho(orientation, rates, float(msg.thrust), int(msg.type_mask))
