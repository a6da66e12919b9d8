"""
Feedback linearization of the attitude dynamics (paper eq. 6-15).

Maps the plant state x = (phi, theta, psi, p, q, r) to z = (phi, phi_dot,
theta, theta_dot, psi, psi_dot) and the torque U to the virtual input
v = N(z) + M(z) u, u = U / I, under which each axis obeys the linear target
system  z_i'' = -z_i - k_i z_i' + v_i.

The law is singular at theta = +-90 deg (tan, sec). A guard angle bounds |theta|
used inside M and N: mode 'saturate' evaluates them at the guard angle (finite,
approximate), mode 'fail' raises ValueError. Neither ever yields NaN.
"""

import math

import numpy as np

from .model import (
    attitude_trig,
    coupling_coefficients,
    euler_rate_matrix,
    euler_rate_matrix_from_trig,
    euler_rate_matrix_inverse,
    euler_rate_matrix_inverse_from_trig,
    euler_rates,
    gyroscopic_coupling_with,
    matvec,
    QuadrotorParams,
)

GUARD_MODES = ('saturate', 'fail')


class FeedbackLinearization:
    """N(z), M(z) and the maps between torque and virtual input."""

    def __init__(self, params: QuadrotorParams, gains, theta_guard_rad: float = np.deg2rad(85.0),
                 guard_mode: str = 'saturate'):
        gains = np.asarray(gains, dtype=float).reshape(-1)
        if gains.shape != (3,) or not np.all(np.isfinite(gains)) or np.any(gains <= 0):
            raise ValueError(f'fl_gains must be three finite numbers > 0, got {gains!r}')
        if not (0.0 < theta_guard_rad < np.pi / 2):
            raise ValueError(
                f'theta guard must be in (0, 90) deg, got {np.rad2deg(theta_guard_rad)!r} deg')
        if guard_mode not in GUARD_MODES:
            raise ValueError(f'theta_guard_mode must be one of {GUARD_MODES}, got {guard_mode!r}')
        self.params = params
        self.inertia = params.inertia
        self._coupling = coupling_coefficients(params.inertia)
        self.gains = gains
        self.theta_guard = float(theta_guard_rad)
        self.guard_mode = guard_mode

    def guarded_theta(self, theta, strict: bool = True):
        """
        Return the theta to use inside M and N, and whether the guard acted.

        ``strict=False`` always saturates (for predicted, not measured, states).
        """
        if np.ndim(theta) == 0:  # the per-step case: plain floats are ~10x cheaper
            return self._guarded_scalar(float(theta), strict)
        theta = np.asarray(theta, dtype=float)
        if not strict:  # predictions of finite states: clip, no checks (np.clip is slower)
            return np.minimum(np.maximum(theta, -self.theta_guard), self.theta_guard), False
        if not np.all(np.isfinite(theta)):
            raise ValueError(f'theta must be finite, got {theta!r}')
        beyond = np.abs(theta) > self.theta_guard
        if strict and self.guard_mode == 'fail' and np.any(beyond):
            self._refuse(float(np.max(np.abs(theta))))
        return np.clip(theta, -self.theta_guard, self.theta_guard), bool(np.any(beyond))

    def _guarded_scalar(self, theta: float, strict: bool):
        if not math.isfinite(theta):
            raise ValueError(f'theta must be finite, got {theta!r}')
        if abs(theta) <= self.theta_guard:
            return theta, False
        if strict and self.guard_mode == 'fail':
            self._refuse(abs(theta))
        return math.copysign(self.theta_guard, theta), True

    def _refuse(self, worst: float):
        raise ValueError(
            f'|theta| = {math.degrees(worst):.2f} deg exceeds the feedback-linearization '
            f'guard of {math.degrees(self.theta_guard):.2f} deg (M(z) is singular at 90 deg)')

    def to_z(self, x):
        """Plant state (..., 6) -> FL state z (..., 6); Omega_dot = W omega."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:  # one state, the per-step case: plain floats
            phi, theta_raw, psi, p, q, r = x.tolist()
            theta, _ = self._guarded_scalar(theta_raw, True)
            phi_d, theta_d, psi_d = euler_rates(phi, theta, p, q, r, math.sin, math.cos)
            return np.array((phi, phi_d, theta_raw, theta_d, psi, psi_d))
        theta, _ = self.guarded_theta(x[..., 1])
        z = np.empty(x.shape)
        z[..., 0::2] = x[..., 0:3]
        z[..., 1::2] = matvec(euler_rate_matrix(x[..., 0], theta), x[..., 3:6])
        return z

    def to_x(self, z):
        """FL state z (..., 6) -> plant state (..., 6); omega = W^-1 Omega_dot."""
        z = np.asarray(z, dtype=float)
        rates = matvec(euler_rate_matrix_inverse(z[..., 0], z[..., 2]), z[..., 1::2])
        return np.concatenate((z[..., 0::2], rates), axis=-1)

    def maps(self, z, strict: bool = True):
        """
        Return N(z), M(z), M(z)^-1 and the guard flag, vectorised over leading axes.

        One pass over the trigonometry serves all three, so the MPC can evaluate
        them along a whole horizon at once.
        """
        z = np.asarray(z, dtype=float)
        phi, phi_d, theta_raw, theta_d, psi, psi_d = (z[..., i] for i in range(6))
        theta, guard = self.guarded_theta(theta_raw, strict)
        trig = attitude_trig(phi, theta)
        m = euler_rate_matrix_from_trig(*trig)
        m_inv = euler_rate_matrix_inverse_from_trig(*trig)
        sigma = gyroscopic_coupling_with(matvec(m_inv, z[..., 1::2]), self._coupling)
        tan_t, sec_t = trig[2] / trig[3], 1.0 / trig[3]
        k = self.gains
        n = matvec(m, sigma)  # W (sigma) part of f, then W_dot omega and the target terms
        n[..., 0] += theta_d * (phi_d * tan_t + psi_d * sec_t) + phi + k[0] * phi_d
        n[..., 1] += -phi_d * psi_d * trig[3] + theta_raw + k[1] * theta_d
        n[..., 2] += theta_d * (phi_d * sec_t + psi_d * tan_t) + psi + k[2] * psi_d
        return n, m, m_inv, guard

    def n_and_m(self, z):
        """Return N(z) (..., 3) and M(z) (..., 3, 3)."""
        n, m, _, _ = self.maps(z)
        return n, m

    def torque(self, z, v):
        """Return the torque U = I M^-1 (v - N)."""
        n, _, m_inv, _ = self.maps(z)
        return self.inertia * matvec(m_inv, np.asarray(v, dtype=float) - n)

    def virtual_input(self, z, torque):
        """Return the virtual input v = N + M U / I."""
        n, m, _, _ = self.maps(z)
        return n + matvec(m, np.asarray(torque, dtype=float) / self.inertia)
