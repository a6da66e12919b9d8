"""
A PX4-style cascaded attitude controller, the industry baseline.

Outer loop: the quaternion attitude P law of PX4 mc_att_control (Brescianini,
Hehn & D'Andrea 2013): roll/pitch (the thrust axis) are corrected first and yaw
is blended in with weight K_yaw / K_roll. The rate setpoint is clipped to the
rate bounds. Inner loop: the PX4 rate PID, derivative on the measured rate,
with an integrator that is clamped and frozen while the output saturates in the
direction the error pushes (anti-windup). Torques are clipped to the bounds.

The law runs on plain-float quaternions (x, y, z, w, scipy's order): a step is a few
dozen multiplications, and scipy's ``Rotation`` objects cost more to build than that.
"""

import math
import time

from flmpc_ros.core.controllers.base import AttitudeController, StepInfo
from flmpc_ros.core.model import euler_quaternion, quaternion_conjugate, quaternion_product
import numpy as np
from scipy.spatial.transform import Rotation

# below this distance from pi (rad) between the thrust axes the half-angle form of the
# tilt loses its axis; there scipy's align_vectors picks one, as the law always did
TILT_FLIP_TOLERANCE = 1e-3


def attitude_rate_setpoint(attitude: Rotation, setpoint: Rotation, gains) -> np.ndarray:
    """PX4 AttitudeControl::update: body-rate setpoint from the attitude error."""
    return np.array(quaternion_rate_setpoint(attitude.as_quat().tolist(),
                                             setpoint.as_quat().tolist(), gains))


def _unit(q) -> tuple:
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def _thrust_axis(q) -> tuple:
    """Return body z in the world frame: the third column of the rotation matrix of q."""
    x, y, z, w = q
    return (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))


def _tilt(e_z, e_z_d) -> tuple:
    """Return the shortest rotation taking the unit vector e_z to the unit vector e_z_d."""
    cross = (e_z[1] * e_z_d[2] - e_z[2] * e_z_d[1], e_z[2] * e_z_d[0] - e_z[0] * e_z_d[2],
             e_z[0] * e_z_d[1] - e_z[1] * e_z_d[0])
    dot = e_z[0] * e_z_d[0] + e_z[1] * e_z_d[1] + e_z[2] * e_z_d[2]
    angle = math.atan2(math.sqrt(cross[0] ** 2 + cross[1] ** 2 + cross[2] ** 2), dot)
    if math.pi - angle < TILT_FLIP_TOLERANCE:  # (near) opposite axes: any normal axis will do
        return tuple(Rotation.align_vectors([e_z_d], [e_z])[0].as_quat().tolist())
    # (cross, 1 + dot) is (axis sin(angle), 1 + cos(angle)), the half-angle quaternion scaled
    return _unit((cross[0], cross[1], cross[2], 1.0 + dot))


def quaternion_rate_setpoint(attitude, setpoint, gains) -> tuple:
    """``attitude_rate_setpoint`` on unit quaternions (x, y, z, w); returns (p, q, r)."""
    attitude, setpoint = _unit(attitude), _unit(setpoint)
    tilt = _tilt(_thrust_axis(attitude), _thrust_axis(setpoint))
    reduced = quaternion_product(tilt, attitude)
    yaw_weight = min(max(gains[2] / gains[0], 0.0), 1.0) if gains[0] > 0 else 0.0
    mix = quaternion_product(quaternion_conjugate(reduced), setpoint)
    if mix[3] < 0:
        mix = (-mix[0], -mix[1], -mix[2], -mix[3])
    yaw_part = _unit((0.0, 0.0, math.sin(yaw_weight * math.asin(min(max(mix[2], -1.0), 1.0))),
                      math.cos(yaw_weight * math.acos(min(max(mix[3], -1.0), 1.0)))))
    error = quaternion_product(quaternion_conjugate(attitude),
                               quaternion_product(reduced, yaw_part))
    scale = 2.0 if error[3] >= 0 else -2.0
    return (scale * error[0] * gains[0], scale * error[1] * gains[1],
            scale * error[2] * gains[0])


class RatePID:
    """
    The PX4 rate PID: derivative on the measured rate, clamped anti-windup integrator.

    The cascaded controller's inner loop, and the rate loop of the simulated autopilot
    (flmpc_ros.sim.autopilot). Gains and torque bounds come from the controller settings.
    """

    def __init__(self, settings):
        self.rate_p = settings['cascaded.rate_p']
        self.rate_i = settings['cascaded.rate_i']
        self.rate_d = settings['cascaded.rate_d']
        self.integrator_limit = settings['cascaded.integrator_limit']
        self.torque_min, self.torque_max = settings['torque_min'], settings['torque_max']
        self.reset()

    def reset(self):
        self.integrator = np.zeros(3)
        self.prev_rates = None

    def update(self, rate_sp, rates, dt: float) -> np.ndarray:
        """Return the torque for one period dt towards ``rate_sp``, clipped to its bounds."""
        error = rate_sp - rates
        rate_dot = np.zeros(3) if self.prev_rates is None else (rates - self.prev_rates) / dt
        self.prev_rates = np.array(rates, dtype=float)
        unsaturated = self.rate_p * error + self.integrator - self.rate_d * rate_dot
        torque = np.clip(unsaturated, self.torque_min, self.torque_max)
        # anti-windup: integrate only where the output is not pushed further into saturation
        pushing = (((torque >= self.torque_max) & (error > 0))
                   | ((torque <= self.torque_min) & (error < 0)))
        self.integrator = np.where(pushing, self.integrator,
                                   self.integrator + self.rate_i * error * dt)
        self.integrator = np.clip(self.integrator, -self.integrator_limit, self.integrator_limit)
        return torque


class CascadedController(AttitudeController):
    """Angle P -> rate PID, saturated to the torque and rate bounds."""

    name = 'cascaded'

    def __init__(self, settings, quad):
        super().__init__(settings, quad)
        self.ts = settings['ts']
        self.attitude_p = tuple(float(g) for g in settings['cascaded.attitude_p'])
        self.rate_pid = RatePID(settings)
        self.rate_min, self.rate_max = settings['rate_min'], settings['rate_max']
        self.reset()

    def reset(self):
        self.rate_pid.reset()
        self._yaw_unwrapped = None

    def step(self, state, reference):
        start = time.perf_counter()
        x, ref = self._prepare(state, reference)
        rate_sp = np.clip(quaternion_rate_setpoint(euler_quaternion(x[0], x[1], x[2]),
                                                   euler_quaternion(ref[0], ref[1], ref[2]),
                                                   self.attitude_p),
                          self.rate_min, self.rate_max)
        torque = self.rate_pid.update(rate_sp, x[3:6], self.ts)
        info = StepInfo(status='n/a', predicted_attitude=ref.copy(), predicted_rates=rate_sp)
        info.step_time_s = time.perf_counter() - start
        return torque, info
