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

from flmpc_ros.core.compiled import kernel
from flmpc_ros.core.model import (
    body_rates_from_trig, coupling_coefficients, coupling_terms, euler_rate_entries,
    euler_rate_inverse_entries, euler_rate_matrix, euler_rate_matrix_inverse, euler_rates,
    euler_rates_from_trig, matvec, QuadrotorParams)
import numpy as np

GUARD_MODES = ('saturate', 'fail')


@kernel
def fl_maps_kernel(states, theta_guard, gains, coupling, n, m, m_inv):
    """
    Write N, M = W and M^-1 = W^-1 of each row z of ``states`` into n, m, m_inv.

    N = W sigma(omega) + W_dot omega + (target terms), omega = W^-1 Omega_dot, with
    theta clipped to the guard inside the trigonometry (its raw value enters N's
    target term, as the target system demands).
    """
    k0, k1, k2 = gains[0], gains[1], gains[2]
    for i in range(states.shape[0]):
        phi, phi_d, theta_raw = states[i, 0], states[i, 1], states[i, 2]
        theta_d, psi, psi_d = states[i, 3], states[i, 4], states[i, 5]
        theta = min(max(theta_raw, -theta_guard), theta_guard)
        sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        p, q, r = body_rates_from_trig(sp, cp, st, ct, phi_d, theta_d, psi_d)
        sigma_p, sigma_q, sigma_r = coupling_terms(p, q, r, coupling)
        w_sigma = euler_rates_from_trig(sp, cp, st, ct, sigma_p, sigma_q, sigma_r)
        tan_t, sec_t = st / ct, 1.0 / ct
        n[i, 0] = w_sigma[0] + theta_d * (phi_d * tan_t + psi_d * sec_t) + phi + k0 * phi_d
        n[i, 1] = w_sigma[1] - phi_d * psi_d * ct + theta_raw + k1 * theta_d
        n[i, 2] = w_sigma[2] + theta_d * (phi_d * sec_t + psi_d * tan_t) + psi + k2 * psi_d
        w01, w02, w11, w12, w21, w22 = euler_rate_entries(sp, cp, st, ct)
        m[i, 0, 0], m[i, 0, 1], m[i, 0, 2] = 1.0, w01, w02
        m[i, 1, 0], m[i, 1, 1], m[i, 1, 2] = 0.0, w11, w12
        m[i, 2, 0], m[i, 2, 1], m[i, 2, 2] = 0.0, w21, w22
        v02, v11, v12, v21, v22 = euler_rate_inverse_entries(sp, cp, st, ct)
        m_inv[i, 0, 0], m_inv[i, 0, 1], m_inv[i, 0, 2] = 1.0, 0.0, v02
        m_inv[i, 1, 0], m_inv[i, 1, 1], m_inv[i, 1, 2] = 0.0, v11, v12
        m_inv[i, 2, 0], m_inv[i, 2, 1], m_inv[i, 2, 2] = 0.0, v21, v22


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
        self.coupling = coupling_coefficients(params.inertia)
        self.gains = gains
        self.theta_guard = float(theta_guard_rad)
        self.guard_mode = guard_mode

    def set_inertia(self, inertia):
        """Use another inertia (an online estimate) from now on: in U = I u and in N."""
        self.inertia = np.array(inertia, dtype=float)
        self.coupling = coupling_coefficients(self.inertia)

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
        them along a whole horizon at once (one compiled loop, see ``compiled``).
        """
        z = np.asarray(z, dtype=float)
        # the measured state: refusals (non-finite, guard_mode 'fail') and the guard flag
        guard = self.guarded_theta(z[..., 2])[1] if strict else False
        states = np.ascontiguousarray(z.reshape(-1, 6))
        count = states.shape[0]
        n, m, m_inv = np.empty((count, 3)), np.empty((count, 3, 3)), np.empty((count, 3, 3))
        self.maps_into(states, n, m, m_inv)
        lead = z.shape[:-1]
        return (n.reshape(lead + (3,)), m.reshape(lead + (3, 3)), m_inv.reshape(lead + (3, 3)),
                guard)

    def maps_into(self, states, n, m, m_inv):
        """Write N, M, M^-1 of the states (k, 6) into n (k, 3), m and m_inv (k, 3, 3)."""
        fl_maps_kernel(states, self.theta_guard, self.gains, self.coupling, n, m, m_inv)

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
