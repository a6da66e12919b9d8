"""
A PX4-style cascaded attitude controller, the industry baseline.

Outer loop: the quaternion attitude P law of PX4 mc_att_control (Brescianini,
Hehn & D'Andrea 2013): roll/pitch (the thrust axis) are corrected first and yaw
is blended in with weight K_yaw / K_roll. The rate setpoint is clipped to the
rate bounds. Inner loop: the PX4 rate PID, derivative on the measured rate,
with an integrator that is clamped and frozen while the output saturates in the
direction the error pushes (anti-windup). Torques are clipped to the bounds.
"""

import time

from flmpc_ros.core.controllers.base import AttitudeController, StepInfo
from flmpc_ros.core.model import euler_to_rotation  # Z-Y-X (phi, theta, psi): body-to-world
import numpy as np
from scipy.spatial.transform import Rotation


def attitude_rate_setpoint(attitude: Rotation, setpoint: Rotation, gains) -> np.ndarray:
    """PX4 AttitudeControl::update: body-rate setpoint from the attitude error."""
    e_z = attitude.apply([0.0, 0.0, 1.0])
    e_z_d = setpoint.apply([0.0, 0.0, 1.0])
    tilt = Rotation.align_vectors([e_z_d], [e_z])[0]  # shortest rotation e_z -> e_z_d
    reduced = tilt * attitude
    yaw_weight = float(np.clip(gains[2] / gains[0], 0.0, 1.0)) if gains[0] > 0 else 0.0
    mix = (reduced.inv() * setpoint).as_quat()  # x, y, z, w (scalar last)
    if mix[3] < 0:
        mix = -mix
    yaw_part = Rotation.from_quat([
        0.0, 0.0, np.sin(yaw_weight * np.arcsin(np.clip(mix[2], -1, 1))),
        np.cos(yaw_weight * np.arccos(np.clip(mix[3], -1, 1)))])
    blended = reduced * yaw_part
    error = (attitude.inv() * blended).as_quat()
    sign = 1.0 if error[3] >= 0 else -1.0
    rate_sp = 2.0 * sign * error[:3] * np.array([gains[0], gains[1], gains[0]])
    return rate_sp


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
        self.attitude_p = settings['cascaded.attitude_p']
        self.rate_pid = RatePID(settings)
        self.rate_min, self.rate_max = settings['rate_min'], settings['rate_max']
        self.reset()

    def reset(self):
        self.rate_pid.reset()
        self._yaw_unwrapped = None

    def step(self, state, reference):
        start = time.perf_counter()
        x, ref = self._prepare(state, reference)
        rate_sp = attitude_rate_setpoint(euler_to_rotation(x[0:3]), euler_to_rotation(ref),
                                         self.attitude_p)
        rate_sp = np.clip(rate_sp, self.rate_min, self.rate_max)
        torque = self.rate_pid.update(rate_sp, x[3:6], self.ts)
        info = StepInfo(status='n/a', predicted_attitude=ref.copy(), predicted_rates=rate_sp)
        info.step_time_s = time.perf_counter() - start
        return torque, info
