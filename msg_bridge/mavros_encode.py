"""
The controller's targets as ``mavros_msgs/AttitudeTarget`` fields: the MAVROS drop-in.

MAVROS's ``setpoint_raw/attitude`` takes AttitudeTarget in ROS frames (orientation
ENU/FLU as REP 103, body_rate FLU) and turns it into SET_ATTITUDE_TARGET (NED/FRD)
itself, so these fields stay in ROS frames. The type_mask bits are MAVLink's
(AttitudeTarget's IGNORE_* constants have the same values) and follow the MAVLink
bridge's rules, ``msg_bridge.encode.type_mask_for``: the rate bits all or none, never
IGNORE_THRUST, IGNORE_ATTITUDE when only rates go. docs/px4_dds.md has the frames.
"""

from dataclasses import dataclass
from typing import Tuple

from flmpc_ros.ros import frames
from msg_bridge import encode

IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class AttitudeTargetFields:
    """mavros_msgs/AttitudeTarget's payload, in ROS frames."""

    type_mask: int
    orientation_xyzw: Tuple[float, float, float, float]
    body_rate_flu: Tuple[float, float, float]
    thrust: float


def attitude_target_fields(mask_mode: str, q_ros_xyzw=None, rates_flu=None,
                           thrust: float = 0.5) -> AttitudeTargetFields:
    """
    Build AttitudeTarget's fields from the controller's next-step attitude and rates.

    The same inputs and checks as ``encode.attitude_target_fields`` (it validates them:
    ValueError on anything non-finite, a non-unit quaternion, a thrust outside [0, 1]);
    an ignored field holds the identity or zeros.
    """
    mavlink = encode.attitude_target_fields(mask_mode, q_ros_xyzw, rates_flu, thrust)
    orientation = IDENTITY_XYZW
    if encode.uses_attitude(mask_mode):
        orientation = tuple(float(v) for v in frames.checked_quaternion_xyzw(q_ros_xyzw))
    rates = encode.ZERO_RATES
    if encode.uses_rates(mask_mode):
        rates = tuple(float(v) for v in frames.checked_vector(rates_flu, 'body rates'))
    return AttitudeTargetFields(mavlink.type_mask, orientation, rates, mavlink.thrust)
