"""
The nonlinear quadrotor attitude model of the paper (eq. 2, 4, 5).

Frames and angles follow the paper: world NED, body FRD, Z-Y-X Euler angles.
State ``x = (phi, theta, psi, p, q, r)``; torque ``U = (U1, U2, U3)`` in N*m.
This module is the only place the plant equations are written; the controllers,
the reproduction CLI and sim_node all call it.
"""

from dataclasses import dataclass
import math

from flmpc_ros.core.compiled import kernel, shared
import numpy as np
from scipy.spatial.transform import Rotation

STATE_SIZE = 6
INPUT_SIZE = 3


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters (paper Table 1)."""

    mass: float = 0.8
    ixx: float = 9.7e-3
    iyy: float = 9.7e-3
    izz: float = 1.7e-2
    arm_length: float = 0.06
    gravity: float = 9.81

    def __post_init__(self):
        for name in ('mass', 'ixx', 'iyy', 'izz', 'arm_length', 'gravity'):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(
                    f'quadrotor parameter {name} must be finite and > 0, got {value!r}')

    @property
    def inertia(self) -> np.ndarray:
        """Diagonal of the inertia matrix, kg*m^2."""
        return np.array([self.ixx, self.iyy, self.izz])

    def replace(self, **overrides) -> 'QuadrotorParams':
        """Copy with some fields changed (used for model-mismatch scenarios)."""
        unknown = set(overrides) - set(self.__dataclass_fields__)
        if unknown:
            raise ValueError(f'unknown quadrotor parameter(s): {sorted(unknown)}')
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values.update({k: float(v) for k, v in overrides.items()})
        return QuadrotorParams(**values)


def gyroscopic_coupling(rates: np.ndarray, inertia: np.ndarray) -> np.ndarray:
    """Return sigma = ((Iy-Iz)/Ix q r, (Iz-Ix)/Iy r p, (Ix-Iy)/Iz p q); rates may be (..., 3)."""
    return gyroscopic_coupling_with(rates, coupling_coefficients(inertia))


def gyroscopic_coupling_with(rates: np.ndarray, coefficients) -> np.ndarray:
    """Return sigma with the coefficients precomputed by ``coupling_coefficients``."""
    sigma = np.empty(np.shape(rates))
    sigma[..., 0], sigma[..., 1], sigma[..., 2] = coupling_terms(
        rates[..., 0], rates[..., 1], rates[..., 2], coefficients)
    return sigma


@shared
def coupling_terms(p, q, r, coefficients):
    """Return the three gyroscopic terms of eq. 2 for scalars of any type."""
    c1, c2, c3 = coefficients
    return c1 * q * r, c2 * r * p, c3 * p * q


def coupling_coefficients(inertia):
    """Return ((Iy-Iz)/Ix, (Iz-Ix)/Iy, (Ix-Iy)/Iz), the gyroscopic terms of eq. 2."""
    ix, iy, iz = (float(value) for value in inertia)
    return (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz


@shared
def euler_rate_entries(sin_phi, cos_phi, sin_theta, cos_theta):
    """
    Return the entries (w01, w02, w11, w12, w21, w22) of W; w00 = 1, the rest are 0.

    Written for any scalar type with arithmetic (floats, numpy arrays, CasADi
    symbols), so that every user of eq. 4 shares this one copy of it.
    """
    tan_t, sec_t = sin_theta / cos_theta, 1.0 / cos_theta
    return (sin_phi * tan_t, cos_phi * tan_t, cos_phi, -sin_phi, sin_phi * sec_t,
            cos_phi * sec_t)


def euler_rates(phi, theta, p, q, r, sin, cos):
    """Return Omega_dot = W(phi, theta) omega (eq. 4) for scalars of any type."""
    return euler_rates_from_trig(sin(phi), cos(phi), sin(theta), cos(theta), p, q, r)


@shared
def euler_rates_from_trig(sin_phi, cos_phi, sin_theta, cos_theta, p, q, r):
    """Return W omega from precomputed sines and cosines."""
    w01, w02, w11, w12, w21, w22 = euler_rate_entries(sin_phi, cos_phi, sin_theta, cos_theta)
    return p + w01 * q + w02 * r, w11 * q + w12 * r, w21 * q + w22 * r


@shared
def euler_rate_inverse_entries(sin_phi, cos_phi, sin_theta, cos_theta):
    """Return the entries (v02, v11, v12, v21, v22) of W^-1; v00 = 1, the rest are 0."""
    return -sin_theta, cos_phi, sin_phi * cos_theta, -sin_phi, cos_phi * cos_theta


def body_rates(phi, theta, phi_dot, theta_dot, psi_dot, sin, cos):
    """Return omega = W^-1(phi, theta) Omega_dot for scalars of any type."""
    return body_rates_from_trig(sin(phi), cos(phi), sin(theta), cos(theta), phi_dot,
                                theta_dot, psi_dot)


@shared
def body_rates_from_trig(sin_phi, cos_phi, sin_theta, cos_theta, phi_dot, theta_dot, psi_dot):
    """Return W^-1 Omega_dot from precomputed sines and cosines."""
    v02, v11, v12, v21, v22 = euler_rate_inverse_entries(sin_phi, cos_phi, sin_theta,
                                                         cos_theta)
    return phi_dot + v02 * psi_dot, v11 * theta_dot + v12 * psi_dot, \
        v21 * theta_dot + v22 * psi_dot


def attitude_dynamics(state, torque, inertia, sin, cos):
    """
    Return eq. 5, (phi', theta', psi', p', q', r'), for scalars of any type.

    ``sin`` and ``cos`` come from the caller's library (math, numpy or CasADi);
    the plant integrator and the benchmark's NMPC peers all evaluate this function.
    """
    return attitude_dynamics_with(state, torque, dynamics_coefficients(inertia), sin, cos)


def dynamics_coefficients(inertia):
    """Return the constants of eq. 2: the three coupling terms and 1/Ix, 1/Iy, 1/Iz."""
    ix, iy, iz = (float(value) for value in inertia)
    return coupling_coefficients(inertia) + (1.0 / ix, 1.0 / iy, 1.0 / iz)


def attitude_dynamics_with(state, torque, coefficients, sin, cos):
    """Return eq. 5 with the constants precomputed by ``dynamics_coefficients``."""
    phi, theta, _, p, q, r = state
    return attitude_dynamics_from_trig(sin(phi), cos(phi), sin(theta), cos(theta), p, q, r,
                                       torque, coefficients)


@shared
def attitude_dynamics_from_trig(sin_phi, cos_phi, sin_theta, cos_theta, p, q, r, torque,
                                coefficients):
    """Return eq. 5 from precomputed sines and cosines of phi and theta."""
    phi_d, theta_d, psi_d = euler_rates_from_trig(sin_phi, cos_phi, sin_theta, cos_theta, p, q, r)
    sigma_p, sigma_q, sigma_r = coupling_terms(p, q, r, coefficients[:3])
    return (phi_d, theta_d, psi_d, sigma_p + torque[0] * coefficients[3],
            sigma_q + torque[1] * coefficients[4], sigma_r + torque[2] * coefficients[5])


def euler_rate_matrix(phi, theta) -> np.ndarray:
    """
    W(phi, theta) with Omega_dot = W omega (eq. 4); equals M(z) of the FL law.

    Accepts scalars or arrays; the result has shape (..., 3, 3). Singular at
    theta = +-90 deg, where tan and sec diverge.
    """
    return euler_rate_matrix_from_trig(*attitude_trig(phi, theta))


def euler_rate_matrix_inverse(phi, theta) -> np.ndarray:
    """Return W^-1, with omega = W^-1 Omega_dot; finite for every angle."""
    return euler_rate_matrix_inverse_from_trig(*attitude_trig(phi, theta))


def attitude_trig(phi, theta):
    """Return sin and cos of phi and theta, the only trigonometry W and W^-1 need."""
    phi = np.asarray(phi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    return np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)


def euler_rate_matrix_from_trig(sin_phi, cos_phi, sin_theta, cos_theta) -> np.ndarray:
    """Build W from precomputed sines and cosines (see ``euler_rate_matrix``)."""
    w = np.zeros(np.shape(sin_phi) + (3, 3))
    w[..., 0, 0] = 1.0
    (w[..., 0, 1], w[..., 0, 2], w[..., 1, 1], w[..., 1, 2], w[..., 2, 1],
     w[..., 2, 2]) = euler_rate_entries(sin_phi, cos_phi, sin_theta, cos_theta)
    return w


def euler_rate_matrix_inverse_from_trig(sin_phi, cos_phi, sin_theta, cos_theta) -> np.ndarray:
    """Build W^-1 from precomputed sines and cosines."""
    w_inv = np.zeros(np.shape(sin_phi) + (3, 3))
    w_inv[..., 0, 0] = 1.0
    (w_inv[..., 0, 2], w_inv[..., 1, 1], w_inv[..., 1, 2], w_inv[..., 2, 1],
     w_inv[..., 2, 2]) = euler_rate_inverse_entries(sin_phi, cos_phi, sin_theta, cos_theta)
    return w_inv


def euler_to_rotation(euler) -> Rotation:
    """Z-Y-X Euler (roll, pitch, yaw) -> rotation (in whichever frame pair they describe)."""
    return Rotation.from_euler('ZYX', [euler[2], euler[1], euler[0]])


def euler_quaternion(roll: float, pitch: float, yaw: float) -> tuple:
    """Return the unit quaternion (x, y, z, w) of Z-Y-X Euler angles; see quaternion_to_euler."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quaternion_product(p, q) -> tuple:
    """Hamilton product p q of (x, y, z, w) quaternions: q first, then p."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return (pw * qx + px * qw + py * qz - pz * qy, pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw, pw * qw - px * qx - py * qy - pz * qz)


def quaternion_conjugate(q) -> tuple:
    """Return the inverse rotation of a unit quaternion (x, y, z, w)."""
    return (-q[0], -q[1], -q[2], q[3])


# Below this distance of pitch from +-90 deg (rad) roll and yaw are not separable: roll is
# set to 0 and yaw carries the combined angle. The attitude then moves by at most about
# this much, far below what any sensor resolves.
GIMBAL_LOCK_TOLERANCE = 1e-10


def quaternion_to_euler(q_xyzw) -> list:
    """
    Convert a unit quaternion (x, y, z, w) to Z-Y-X Euler [roll, pitch, yaw] (plain floats).

    The direct method of Bernardes & Viollet (2022), which scipy's ``as_euler`` also uses:
    pitch from the two half-angle norms, and roll +- yaw from two atan2 of quaternion
    components, so the result is the same attitude to rounding at every pitch, including
    +-90 deg. There (within ``GIMBAL_LOCK_TOLERANCE``) roll is 0 and yaw is yaw - roll at
    +90 deg, yaw + roll at -90 deg. Yaw and roll in (-pi, pi].
    """
    x, y, z, w = q_xyzw
    # R = Rz(yaw) Ry(pitch) Rx(roll) is the extrinsic x-y-z sequence; these are its
    # permuted components: pitch + 90 deg = 2 atan2(|(c, d)|, |(a, b)|)
    a, b, c, d = w - y, x + z, y + w, z - x
    norm_ab, norm_cd = math.hypot(a, b), math.hypot(c, d)
    pitch = 2.0 * math.atan2(norm_cd, norm_ab) - 0.5 * math.pi
    half_sum, half_diff = math.atan2(b, a), math.atan2(d, c)  # (yaw + roll) / 2, (yaw - roll) / 2
    lock = GIMBAL_LOCK_TOLERANCE / math.sqrt(2.0)  # |(a, b)| or |(c, d)| at that pitch distance
    if norm_ab <= lock:  # pitch +90 deg: only yaw - roll is defined
        roll, yaw = 0.0, 2.0 * half_diff
    elif norm_cd <= lock:  # pitch -90 deg: only yaw + roll is defined
        roll, yaw = 0.0, 2.0 * half_sum
    else:
        roll, yaw = half_sum - half_diff, half_sum + half_diff
    return [_wrap_angle(roll), pitch, _wrap_angle(yaw)]


def _wrap_angle(angle: float) -> float:
    """Return the angle moved by whole turns into (-pi, pi]."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def rotation_to_euler(rotation: Rotation) -> np.ndarray:
    """Rotation -> Z-Y-X Euler (roll, pitch, yaw), yaw in (-pi, pi]; see quaternion_to_euler."""
    return np.array(quaternion_to_euler(rotation.as_quat()))


def matvec(matrices, vectors) -> np.ndarray:
    """Batched matrix-vector product (..., n, m) @ (..., m) -> (..., n)."""
    return np.matmul(matrices, vectors[..., None])[..., 0]


def state_derivative(x: np.ndarray, torque: np.ndarray, params: QuadrotorParams) -> np.ndarray:
    """Right-hand side of eq. 5: (Omega_dot, omega_dot), for one state."""
    # plain floats and math: a 6-vector is too small for numpy's per-call overhead
    values = attitude_dynamics(np.asarray(x, dtype=float).tolist(),
                               np.asarray(torque, dtype=float).tolist(),
                               (params.ixx, params.iyy, params.izz), math.sin, math.cos)
    return np.array(values)


def rk4_step(derivative, x, dt: float):
    """
    Take one classical Runge-Kutta step of ``x' = derivative(x)``.

    ``x`` and what ``derivative`` returns are sequences of floats (or arrays); the
    step works element by element on plain floats, which for a 6-state model is
    several times faster than numpy's per-call overhead. Returns a list.
    """
    half, sixth = 0.5 * dt, dt / 6.0
    k1 = derivative(x)
    k2 = derivative([a + half * b for a, b in zip(x, k1)])
    k3 = derivative([a + half * b for a, b in zip(x, k2)])
    k4 = derivative([a + dt * b for a, b in zip(x, k3)])
    return [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]


def integrate_held(x, torque, coefficients, dt: float, max_substep: float) -> list:
    """
    Return eq. 5 integrated over ``dt`` by RK4 with ``torque`` held, in equal substeps.

    ``x`` and ``torque`` are lists of floats, ``coefficients`` from
    ``dynamics_coefficients``; the substeps are the fewest of at most ``max_substep``.
    The plant and the delay compensation both integrate with it; no checks here.
    """
    substeps = max(1, int(math.ceil(dt / max_substep - 1e-9)))
    h = dt / substeps

    def derivative(state):
        return attitude_dynamics_with(state, torque, coefficients, math.sin, math.cos)

    for _ in range(substeps):
        x = rk4_step(derivative, x, h)
    return x


class QuadrotorPlant:
    """
    The nonlinear attitude plant, integrated with fixed-step RK4.

    Contract (as crazyflie_sim's backend): ``step(torque, dt)`` advances the true
    state with the torque held (zero-order hold) over ``dt``; ``state`` and
    ``time`` read it. Noise and disturbances are separate layers (``scenario``).
    """

    def __init__(self, params: QuadrotorParams, x0=None, max_substep: float = 1e-3):
        if not (np.isfinite(max_substep) and max_substep > 0):
            raise ValueError(f'max_substep must be > 0 s, got {max_substep!r}')
        self.params = params
        self._coefficients = dynamics_coefficients(params.inertia)
        self.max_substep = float(max_substep)
        self.reset(x0)

    def reset(self, x0=None, time: float = 0.0):
        x0 = np.zeros(STATE_SIZE) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (STATE_SIZE,) or not np.all(np.isfinite(x0)):
            raise ValueError(
                f'initial state must be 6 finite numbers (phi, theta, psi, p, q, r), got {x0!r}')
        self._x = x0.copy()
        self._time = float(time)

    @property
    def state(self) -> np.ndarray:
        return self._x.copy()

    @property
    def time(self) -> float:
        return self._time

    def step(self, torque, dt: float) -> np.ndarray:
        """Advance by dt with the torque held; return the new state."""
        return self.step_many(torque, dt, 1)[-1]

    def step_many(self, torque, dt: float, count: int) -> np.ndarray:
        """
        Advance ``count`` steps of dt with the torque held; return the states (count, 6).

        The same as ``count`` calls of ``step``, with the checks done once.
        """
        torque = np.asarray(torque, dtype=float).reshape(-1)
        if torque.shape != (INPUT_SIZE,) or not np.all(np.isfinite(torque)):
            raise ValueError(f'torque must be 3 finite numbers in N*m, got {torque!r}')
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f'dt must be > 0 s, got {dt!r}')
        x, states, u = self._x.tolist(), [], torque.tolist()
        for _ in range(count):
            x = integrate_held(x, u, self._coefficients, dt, self.max_substep)
            states.append(x)
        self._x = np.array(x)
        self._time += dt * count
        return np.array(states)


def state_jacobians(x: np.ndarray, params: QuadrotorParams):
    """Analytic A = df/dx and B = df/dU of eq. 5 at state x (B does not depend on U)."""
    augmented = np.zeros((STATE_SIZE, STATE_SIZE + INPUT_SIZE + 1))
    affine_model_kernel(np.asarray(x, dtype=float), np.zeros(INPUT_SIZE),
                        dynamics_coefficients(params.inertia), augmented)
    return augmented[:, :STATE_SIZE].copy(), augmented[:, STATE_SIZE:-1].copy()


@kernel
def affine_model_kernel(x, torque, coefficients, out):
    """
    Write eq. 5 linearized at (x, torque) into out = [A | B | f(x, torque)], (6, 10).

    A = df/dx (analytic), B = df/dU = diag(1/I) in the rate rows; only the non-zero
    entries are written (out starts zeroed and keeps its structural zeros).
    """
    phi, theta, p, q, r = x[0], x[1], x[3], x[4], x[5]
    sp, cp, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    tt, sec = st / ct, 1.0 / ct
    out[0, 0] = (cp * q - sp * r) * tt
    out[1, 0] = -sp * q - cp * r
    out[2, 0] = (cp * q - sp * r) * sec
    out[0, 1] = (sp * q + cp * r) * sec * sec
    out[2, 1] = (sp * q + cp * r) * sec * tt
    w01, w02, w11, w12, w21, w22 = euler_rate_entries(sp, cp, st, ct)
    out[0, 3], out[0, 4], out[0, 5] = 1.0, w01, w02
    out[1, 4], out[1, 5], out[2, 4], out[2, 5] = w11, w12, w21, w22
    c1, c2, c3 = coefficients[0], coefficients[1], coefficients[2]
    out[3, 4], out[3, 5] = c1 * r, c1 * q
    out[4, 3], out[4, 5] = c2 * r, c2 * p
    out[5, 3], out[5, 4] = c3 * q, c3 * p
    out[3, 6], out[4, 7], out[5, 8] = coefficients[3], coefficients[4], coefficients[5]
    f = attitude_dynamics_from_trig(sp, cp, st, ct, p, q, r, torque, coefficients)
    for row in range(6):
        out[row, 9] = f[row]
