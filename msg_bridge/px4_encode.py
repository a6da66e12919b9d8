"""
Pure conversions of ``px4_dds_bridge``: controller outputs <-> px4_msgs fields.

No ROS, no px4_msgs: plain numbers in, plain numbers out, so the rules are tested
without a middleware. Every frame change goes through ``flmpc_ros.ros.frames``:

- PX4's VehicleAttitude.q is the rotation body FRD -> world NED, ordered (w, x, y, z):
  MAVLink's convention, so ``frames.mavlink_quaternion_to_ros`` and
  ``frames.ros_quaternion_to_mavlink`` convert it;
- body vectors (rates, torques) go FLU <-> FRD through ``frames.body_flu_to_frd``;
- PX4's thrust vectors are body FRD, so a multicopter's collective thrust T in [0, 1]
  is (0, 0, -T).

PX4 takes VehicleTorqueSetpoint normalized to [-1, 1] per axis; ``normalized_torque``
divides by a per-axis torque that +-1 stands for (``torque_max_nm``) and clamps.

PX4 timestamps are microseconds since PX4 booted. ``Px4TimeBase`` keeps the offset
between that clock and a local monotonic one, from the timestamps PX4 sends, so the
bridge can stamp its own messages in PX4's time and tell how old PX4's samples are.
"""

from dataclasses import dataclass
import math
from typing import Dict, Optional, Sequence, Tuple

from flmpc_ros.ros import frames
from flmpc_ros.ros.choices import PX4_DDS_MODES as MODES
import numpy as np

US_PER_S = 1_000_000
# OffboardControlMode flag that each mode streams
MODE_FLAGS = {'thrust_and_torque': 'thrust_and_torque', 'body_rate': 'body_rate',
              'attitude': 'attitude'}
OFFBOARD_FLAGS = ('position', 'velocity', 'acceleration', 'attitude', 'body_rate',
                  'thrust_and_torque', 'direct_actuator')
FLOAT32_MAX = float(np.finfo(np.float32).max)
ODOMETRY_POSE_FRAMES = (1, 2)   # VehicleOdometry.POSE_FRAME_NED, POSE_FRAME_FRD


def offboard_flags(mode: str) -> Dict[str, bool]:
    """Return the OffboardControlMode booleans for ``mode``: exactly its own flag set."""
    if mode not in MODES:
        raise ValueError(f'mode must be one of {", ".join(MODES)}, got {mode!r}')
    return {name: name == MODE_FLAGS[mode] for name in OFFBOARD_FLAGS}


def normalized_torque(torque_flu, torque_max_nm) -> Tuple[list, bool]:
    """
    Return (VehicleTorqueSetpoint.xyz, clamped?) for a body torque in N*m, FLU.

    xyz_i = clamp(tau_frd_i / torque_max_nm_i, -1, 1). ValueError if the torque is not
    3 finite numbers or a torque_max_nm is not > 0.
    """
    limits = frames.checked_vector(torque_max_nm, 'torque_max_nm')
    if np.any(limits <= 0.0):
        raise ValueError(f'torque_max_nm must be > 0 per axis, got {limits.tolist()}')
    torque_frd = frames.body_flu_to_frd(frames.checked_vector(torque_flu, 'torque'))
    scaled = torque_frd / limits
    clipped = np.clip(scaled, -1.0, 1.0)
    return [float(v) for v in clipped], bool(np.any(clipped != scaled))


def torque_from_normalized(xyz_frd, torque_max_nm) -> np.ndarray:
    """Return the body torque in N*m, FRD, that PX4's normalized xyz stands for."""
    xyz = frames.checked_vector(xyz_frd, 'VehicleTorqueSetpoint.xyz')
    if np.any(np.abs(xyz) > 1.0):
        raise ValueError(f'normalized torque must be in [-1, 1], got {xyz.tolist()}')
    return xyz * frames.checked_vector(torque_max_nm, 'torque_max_nm')


def thrust_body(thrust: float) -> list:
    """Return PX4's body FRD thrust vector for a collective thrust in [0, 1]."""
    thrust = float(thrust)
    if not 0.0 <= thrust <= 1.0:
        raise ValueError(f'thrust must be in [0, 1], got {thrust!r}')
    return [0.0, 0.0, -thrust]


def newton_scaling(hover_thrust: float, hover_thrust_n: float) -> float:
    """Return the factor newton -> normalized: hover_thrust at the hover force hover_thrust_n."""
    if not (math.isfinite(hover_thrust_n) and hover_thrust_n > 0.0):
        raise ValueError(f'hover_thrust_n must be > 0 N, got {hover_thrust_n!r}')
    return float(hover_thrust) / float(hover_thrust_n)


def rates_setpoint_fields(rates_flu) -> list:
    """Return VehicleRatesSetpoint (roll, pitch, yaw) in rad/s, FRD, from FLU body rates."""
    rates = frames.body_flu_to_frd(frames.checked_vector(rates_flu, 'body rates'))
    _check_float32(rates, 'body rates')
    return [float(v) for v in rates]


@dataclass(frozen=True)
class AttitudeSetpointFields:
    """VehicleAttitudeSetpoint's attitude: q_d (FRD -> NED, w x y z) and its Z-Y-X Euler."""

    q_d: Tuple[float, float, float, float]
    roll_body: float
    pitch_body: float
    yaw_body: float


def attitude_setpoint_fields(q_ros_xyzw) -> AttitudeSetpointFields:
    """Return the attitude fields of VehicleAttitudeSetpoint for a REP 103 orientation."""
    q_wxyz = frames.ros_quaternion_to_mavlink(q_ros_xyzw)
    euler = frames.mavlink_quaternion_to_core_euler(q_wxyz)
    return AttitudeSetpointFields(tuple(float(v) for v in q_wxyz),
                                  *(float(v) for v in euler))


@dataclass(frozen=True)
class Px4State:
    """VehicleAttitude + VehicleAngularVelocity in REP 103 (ENU/FLU, x y z w; FLU rad/s)."""

    orientation_xyzw: np.ndarray
    angular_velocity_flu: np.ndarray


def ros_state(q_wxyz, rates_frd, what: str = 'VehicleAttitude') -> Px4State:
    """Convert PX4's q (FRD -> NED, w x y z) and body rates (FRD) to REP 103."""
    orientation = frames.px4_quaternion_to_ros(_finite(q_wxyz, f'{what}.q', 4))
    return Px4State(orientation, ros_rates(rates_frd, f'{what} body rates'))


def ros_rates(rates_frd, what: str = 'VehicleAngularVelocity.xyz') -> np.ndarray:
    """Convert PX4 body rates (rad/s, FRD: VehicleAngularVelocity.xyz, gyro_rad) to FLU."""
    return frames.body_frd_to_flu(_finite(rates_frd, what, 3))


def odometry_state(q_wxyz, angular_velocity_frd, pose_frame: int) -> Px4State:
    """
    Convert VehicleOdometry's q and angular_velocity (one estimator sample) to REP 103.

    PX4 marks an unknown attitude or rate with NaN and a pose frame it cannot name with
    POSE_FRAME_UNKNOWN: those are ValueErrors. POSE_FRAME_FRD (no heading reference) is
    taken as VehicleAttitude's q is: relative to the estimator's own heading.
    """
    if int(pose_frame) not in ODOMETRY_POSE_FRAMES:
        raise ValueError(f'VehicleOdometry.pose_frame {int(pose_frame)} is not NED (1) or '
                         'FRD (2)')
    return ros_state(q_wxyz, angular_velocity_frd, 'VehicleOdometry')


def px4_attitude(q_ros_xyzw) -> list:
    """Return PX4's VehicleAttitude.q (FRD -> NED, w x y z) for a REP 103 orientation."""
    return [float(v) for v in frames.ros_quaternion_to_mavlink(q_ros_xyzw)]


def _finite(values, what: str, size: int) -> list:
    values = [float(v) for v in values]
    if len(values) != size or not all(math.isfinite(v) for v in values):
        raise ValueError(f'{what} must be {size} finite numbers, got {values}')
    return values


def _check_float32(values, what: str) -> None:
    if np.any(np.abs(np.asarray(values, dtype=float)) > FLOAT32_MAX):
        raise ValueError(f'{what} does not fit a float32: {list(values)}')


class Px4TimeBase:
    """
    PX4's microsecond clock, estimated from the timestamps PX4 sends.

    ``observe(px4_us, local_s)`` takes a PX4 timestamp and the local monotonic time it
    arrived. The offset PX4 - local is the largest seen (the least-delayed sample; a
    late sample cannot pull the clock back). A sample more than ``reset_after_s``
    behind the estimate means PX4 restarted: the estimate starts again from it.
    """

    def __init__(self, reset_after_s: float = 2.0):
        if not (math.isfinite(reset_after_s) and reset_after_s > 0.0):
            raise ValueError(f'reset_after_s must be > 0, got {reset_after_s!r}')
        self.reset_after_us = reset_after_s * US_PER_S
        self.offset_us: Optional[float] = None
        self.resets = 0

    @property
    def synced(self) -> bool:
        """Say whether a PX4 timestamp has been seen."""
        return self.offset_us is not None

    def observe(self, px4_us: int, local_s: float) -> None:
        """Take one PX4 timestamp (us) that arrived at local monotonic time ``local_s``."""
        offset = float(px4_us) - local_s * US_PER_S
        if self.offset_us is None:
            self.offset_us = offset
        elif offset < self.offset_us - self.reset_after_us:
            self.offset_us = offset
            self.resets += 1
        else:
            self.offset_us = max(self.offset_us, offset)

    def now_us(self, local_s: float) -> int:
        """Return PX4's time (us) at local monotonic time ``local_s``; 0 before any sample."""
        if self.offset_us is None:
            return 0
        return max(0, int(round(local_s * US_PER_S + self.offset_us)))

    def age_s(self, px4_us: int, local_s: float) -> float:
        """Return how old a PX4 timestamp is at ``local_s`` (inf before any sample)."""
        if self.offset_us is None:
            return math.inf
        return (self.now_us(local_s) - int(px4_us)) / US_PER_S


class SampleLog:
    """
    Which PX4 sample each state the bridge published came from.

    The controller stamps its outputs with the header stamp of the state they answer,
    so ``sample_for(stamp_ns)`` gives the PX4 ``timestamp_sample`` a setpoint answers.
    Keeps the last ``size`` states.
    """

    def __init__(self, size: int = 256):
        self.size = int(size)
        self._samples: Dict[int, int] = {}

    def add(self, stamp_ns: int, timestamp_sample_us: int) -> None:
        """Record that the state stamped ``stamp_ns`` is PX4's sample ``timestamp_sample_us``."""
        self._samples[int(stamp_ns)] = int(timestamp_sample_us)
        while len(self._samples) > self.size:
            del self._samples[next(iter(self._samples))]

    def sample_for(self, stamp_ns: int) -> Optional[int]:
        """Return the PX4 sample of the state stamped ``stamp_ns`` (None: not one of ours)."""
        return self._samples.get(int(stamp_ns))


def pair_fresh(sample_a_us: int, sample_b_us: int, max_skew_s: float) -> bool:
    """Say whether two PX4 samples are within ``max_skew_s`` of each other."""
    return abs(int(sample_a_us) - int(sample_b_us)) <= max_skew_s * US_PER_S


def as_float_list(values: Sequence[float]) -> list:
    """Return ``values`` as plain floats (what the px4_msgs array fields take)."""
    return [float(v) for v in values]
