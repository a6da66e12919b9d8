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

import numpy as np

from .model import (
    euler_rate_matrix,
    euler_rate_matrix_inverse,
    gyroscopic_coupling,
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
        self.gains = gains
        self.theta_guard = float(theta_guard_rad)
        self.guard_mode = guard_mode

    def guarded_theta(self, theta):
        """Theta to use inside M and N, and whether the guard acted."""
        theta = np.asarray(theta, dtype=float)
        if not np.all(np.isfinite(theta)):
            raise ValueError(f'theta must be finite, got {theta!r}')
        beyond = np.abs(theta) > self.theta_guard
        if np.any(beyond) and self.guard_mode == 'fail':
            worst = float(np.max(np.abs(theta)))
            raise ValueError(
                f'|theta| = {np.rad2deg(worst):.2f} deg exceeds the feedback-linearization '
                f'guard of {np.rad2deg(self.theta_guard):.2f} deg (M(z) is singular at 90 deg)')
        return np.clip(theta, -self.theta_guard, self.theta_guard), bool(np.any(beyond))

    def to_z(self, x):
        """Plant state (..., 6) -> FL state z (..., 6); Omega_dot = W omega."""
        x = np.asarray(x, dtype=float)
        theta, _ = self.guarded_theta(x[..., 1])
        euler_dot = np.einsum('...ij,...j->...i', euler_rate_matrix(x[..., 0], theta), x[..., 3:6])
        return np.stack((x[..., 0], euler_dot[..., 0], x[..., 1], euler_dot[..., 1],
                         x[..., 2], euler_dot[..., 2]), axis=-1)

    def to_x(self, z):
        """FL state z (..., 6) -> plant state (..., 6); omega = W^-1 Omega_dot."""
        z = np.asarray(z, dtype=float)
        euler_dot = z[..., 1::2]
        rates = np.einsum('...ij,...j->...i', euler_rate_matrix_inverse(z[..., 0], z[..., 2]),
                          euler_dot)
        return np.concatenate((z[..., 0::2], rates), axis=-1)

    def n_and_m(self, z):
        """N(z) (..., 3) and M(z) (..., 3, 3); vectorised over leading axes."""
        z = np.asarray(z, dtype=float)
        phi, phi_d, theta_raw, theta_d, psi, psi_d = (z[..., i] for i in range(6))
        theta, _ = self.guarded_theta(theta_raw)
        m = euler_rate_matrix(phi, theta)
        euler_dot = z[..., 1::2]
        rates = np.einsum('...ij,...j->...i', euler_rate_matrix_inverse(phi, theta), euler_dot)
        sigma = gyroscopic_coupling(rates, self.inertia)
        tan_t, sec_t = np.tan(theta), 1.0 / np.cos(theta)
        w_dot_omega = np.stack((
            theta_d * (phi_d * tan_t + psi_d * sec_t),
            -phi_d * psi_d * np.cos(theta),
            theta_d * (phi_d * sec_t + psi_d * tan_t)), axis=-1)
        f = w_dot_omega + np.einsum('...ij,...j->...i', m, sigma)
        k = self.gains
        n = f + np.stack((phi + k[0] * phi_d, theta_raw + k[1] * theta_d, psi + k[2] * psi_d),
                         axis=-1)
        return n, m

    def torque(self, z, v):
        """U = I M^-1 (v - N)."""
        n, m = self.n_and_m(z)
        z = np.asarray(z, dtype=float)
        theta, _ = self.guarded_theta(z[..., 2])
        m_inv = euler_rate_matrix_inverse(z[..., 0], theta)
        return self.inertia * np.einsum('...ij,...j->...i', m_inv, np.asarray(v) - n)

    def virtual_input(self, z, torque):
        """Return the virtual input v = N + M U / I."""
        n, m = self.n_and_m(z)
        return n + np.einsum('...ij,...j->...i', m, np.asarray(torque) / self.inertia)
