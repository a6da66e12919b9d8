"""
Tests of flmpc_ros.core.model against independent references.

The references are scipy's rotation algebra, the paper's equations (docs/controller.md) typed
again here, Euler's rigid-body equations in vector form, scipy's DOP853
integrator and central finite differences.
"""

from flmpc_ros.core.model import (
    euler_rate_matrix, euler_rate_matrix_inverse, gyroscopic_coupling, QuadrotorParams,
    QuadrotorPlant, rk4_step, state_derivative, state_jacobians)
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

PARAMS = QuadrotorParams()


def _random_state(rng, theta_max=1.2, rate_max=1.5):
    """Return a random plant state (phi, theta, psi, p, q, r) away from theta = +-90 deg."""
    angles = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-theta_max, theta_max),
                       rng.uniform(-np.pi, np.pi)])
    return np.concatenate((angles, rng.uniform(-rate_max, rate_max, 3)))


def _vee(skew):
    """Return the vector of a 3x3 skew-symmetric matrix."""
    return np.array([skew[2, 1], skew[0, 2], skew[1, 0]])


def _reference_ivp(x0, torque, params, t_end):
    """Integrate eq. 5 with DOP853; the right-hand side is typed here, not imported."""
    ix, iy, iz = params.ixx, params.iyy, params.izz

    def rhs(_, x):
        phi, theta, _psi, p, q, r = x
        return np.array([
            p + np.sin(phi) * np.tan(theta) * q + np.cos(phi) * np.tan(theta) * r,
            np.cos(phi) * q - np.sin(phi) * r,
            (np.sin(phi) * q + np.cos(phi) * r) / np.cos(theta),
            (iy - iz) / ix * q * r + torque[0] / ix,
            (iz - ix) / iy * r * p + torque[1] / iy,
            (ix - iy) / iz * p * q + torque[2] / iz,
        ])

    sol = solve_ivp(rhs, (0.0, t_end), x0, method='DOP853', rtol=1e-12, atol=1e-12)
    assert sol.success
    return sol.y[:, -1]


def test_w_inverse_matches_body_rates_of_scipy_rotation():
    """Body rates skew(R^T dR/dt) of a Z-Y-X Euler trajectory equal W^-1 Omega_dot."""
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(20):
        euler0 = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-1.4, 1.4),
                           rng.uniform(-np.pi, np.pi)])
        euler_dot = rng.uniform(-2.0, 2.0, 3)

        def rotation(t, euler0=euler0, euler_dot=euler_dot):
            phi, theta, psi = euler0 + euler_dot * t
            return Rotation.from_euler('ZYX', [psi, theta, phi]).as_matrix()

        r_dot = (rotation(h) - rotation(-h)) / (2.0 * h)
        skew = rotation(0.0).T @ r_dot
        np.testing.assert_allclose(skew, -skew.T, atol=1e-8)
        omega = _vee(skew)
        w_inv = euler_rate_matrix_inverse(euler0[0], euler0[1])
        np.testing.assert_allclose(w_inv @ euler_dot, omega, atol=1e-8)
        w = euler_rate_matrix(euler0[0], euler0[1])
        np.testing.assert_allclose(w @ omega, euler_dot, atol=1e-6)


def test_w_times_w_inverse_is_identity_vectorised():
    """W @ W^-1 = I, for scalars and for batches of angles."""
    rng = np.random.default_rng(12)
    phi = rng.uniform(-np.pi, np.pi, (4, 5))
    theta = rng.uniform(-1.5, 1.5, (4, 5))
    w = euler_rate_matrix(phi, theta)
    w_inv = euler_rate_matrix_inverse(phi, theta)
    assert w.shape == (4, 5, 3, 3)
    assert w_inv.shape == (4, 5, 3, 3)
    eye = np.broadcast_to(np.eye(3), w.shape)
    np.testing.assert_allclose(w @ w_inv, eye, atol=1e-10)
    np.testing.assert_allclose(w_inv @ w, eye, atol=1e-10)
    for i, j in ((0, 0), (3, 4)):
        single = euler_rate_matrix(phi[i, j], theta[i, j])
        assert single.shape == (3, 3)
        np.testing.assert_allclose(single, w[i, j], rtol=0, atol=0)


def test_w_singular_at_ninety_degrees_but_inverse_finite():
    """At theta = +-90 deg W^-1 is finite and rank 2; det W = 1/cos(theta) diverges."""
    for theta in (np.pi / 2, -np.pi / 2):
        for phi in (0.0, 0.3, -2.0):
            with np.errstate(all='raise'):
                w_inv = euler_rate_matrix_inverse(phi, theta)
            assert np.all(np.isfinite(w_inv))
            assert abs(np.linalg.det(w_inv)) < 1e-12
            assert np.linalg.matrix_rank(w_inv, tol=1e-9) == 2
    for theta in np.deg2rad([0.0, 30.0, 60.0, 89.0, 89.99]):
        phi = 0.7
        w_inv = euler_rate_matrix_inverse(phi, theta)
        np.testing.assert_allclose(np.linalg.det(w_inv), np.cos(theta), atol=1e-15)
        w = euler_rate_matrix(phi, theta)
        np.testing.assert_allclose(np.linalg.det(w) * np.cos(theta), 1.0, rtol=1e-8)


def test_state_derivative_matches_hand_written_eq5():
    """state_derivative equals the paper's eq. 5 typed independently here."""
    rng = np.random.default_rng(13)
    for _ in range(30):
        ix, iy, iz = rng.uniform(1e-3, 5e-2, 3)
        params = QuadrotorParams(ixx=ix, iyy=iy, izz=iz)
        phi, theta, _psi, p, q, r = _random_state(rng, theta_max=1.5, rate_max=5.0)
        torque = rng.uniform(-1.0, 1.0, 3)
        sphi, cphi = np.sin(phi), np.cos(phi)
        expected = np.array([
            p + sphi * np.tan(theta) * q + cphi * np.tan(theta) * r,
            cphi * q - sphi * r,
            sphi / np.cos(theta) * q + cphi / np.cos(theta) * r,
            (iy - iz) / ix * q * r + torque[0] / ix,
            (iz - ix) / iy * r * p + torque[1] / iy,
            (ix - iy) / iz * p * q + torque[2] / iz,
        ])
        x = np.array([phi, theta, _psi, p, q, r])
        np.testing.assert_allclose(state_derivative(x, torque, params), expected,
                                   rtol=1e-12, atol=1e-12)


def test_gyroscopic_coupling_matches_euler_equations_vector_form():
    """I w' = -w x I w + tau with tau = 0 gives w' = sigma, batched or not."""
    rng = np.random.default_rng(14)
    for _ in range(10):
        inertia = rng.uniform(1e-3, 5e-2, 3)
        rates = rng.uniform(-10.0, 10.0, (7, 3))
        expected = -np.cross(rates, rates * inertia) / inertia
        np.testing.assert_allclose(gyroscopic_coupling(rates, inertia), expected,
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gyroscopic_coupling(rates[2], inertia), expected[2],
                                   rtol=1e-12, atol=1e-12)


def test_state_derivative_rates_part_is_euler_equations_with_torque():
    """The omega_dot part of state_derivative is I^-1 (tau - w x I w)."""
    rng = np.random.default_rng(15)
    for _ in range(10):
        x = _random_state(rng, rate_max=8.0)
        torque = rng.uniform(-0.5, 0.5, 3)
        inertia = PARAMS.inertia
        omega = x[3:6]
        expected = (torque - np.cross(omega, inertia * omega)) / inertia
        np.testing.assert_allclose(state_derivative(x, torque, PARAMS)[3:6], expected,
                                   rtol=1e-12, atol=1e-10)


def test_rk4_fourth_order_convergence():
    """Halving dt divides the RK4 error over 1 s by about 16."""
    rng = np.random.default_rng(16)
    for _ in range(3):
        x0 = _random_state(rng, theta_max=0.6, rate_max=1.0)
        torque = rng.uniform(-0.01, 0.01, 3)
        reference = _reference_ivp(x0, torque, PARAMS, 1.0)

        def derivative(x, torque=torque):
            return state_derivative(x, torque, PARAMS)

        errors = []
        for steps in (10, 20, 40):
            x = x0
            for _ in range(steps):
                x = rk4_step(derivative, x, 1.0 / steps)
            errors.append(np.max(np.abs(x - reference)))
        ratios = np.array(errors[:-1]) / np.array(errors[1:])
        assert np.all((ratios > 14.0) & (ratios < 18.5)), (errors, ratios)


def test_plant_matches_dop853_over_one_second():
    """QuadrotorPlant.step over 1 s agrees with solve_ivp(DOP853, rtol=1e-12)."""
    rng = np.random.default_rng(17)
    for _ in range(4):
        x0 = _random_state(rng, theta_max=0.6, rate_max=1.0)
        torque = rng.uniform(-0.02, 0.02, 3)
        plant = QuadrotorPlant(PARAMS, x0=x0, max_substep=1e-3)
        x1 = plant.step(torque, 1.0)
        np.testing.assert_allclose(x1, _reference_ivp(x0, torque, PARAMS, 1.0),
                                   rtol=0, atol=1e-10)
        assert plant.time == pytest.approx(1.0)
        np.testing.assert_array_equal(plant.state, x1)


def test_plant_step_with_dt_not_a_multiple_of_max_substep():
    """Step by dt = 0.0125 with max_substep 1e-3: 13 equal substeps landing on dt."""
    rng = np.random.default_rng(18)
    x0 = _random_state(rng, theta_max=0.6, rate_max=1.0)
    torque = np.array([0.01, -0.02, 0.005])
    dt = 0.0125
    plant = QuadrotorPlant(PARAMS, x0=x0, max_substep=1e-3)
    x1 = plant.step(torque, dt)

    def derivative(x):
        return state_derivative(x, torque, PARAMS)

    x = x0.copy()
    for _ in range(13):
        x = rk4_step(derivative, x, dt / 13)
    np.testing.assert_allclose(x1, x, rtol=0, atol=1e-14)
    np.testing.assert_allclose(x1, _reference_ivp(x0, torque, PARAMS, dt), rtol=0, atol=1e-13)
    assert plant.time == pytest.approx(dt, abs=1e-15)
    x2 = plant.step(torque, 0.0003)
    np.testing.assert_allclose(x2, rk4_step(derivative, x1, 0.0003), rtol=0, atol=1e-15)
    assert plant.time == pytest.approx(dt + 0.0003, abs=1e-15)


def test_plant_reset_and_state_is_a_copy():
    """reset() sets state and time; mutating the returned state leaves the plant alone."""
    plant = QuadrotorPlant(PARAMS)
    np.testing.assert_array_equal(plant.state, np.zeros(6))
    plant.reset([0.1, 0.2, 0.3, 0.0, 0.0, 0.0], time=2.5)
    state = plant.state
    state[0] = 99.0
    assert plant.state[0] == pytest.approx(0.1)
    assert plant.time == 2.5


def test_state_jacobians_match_central_finite_differences():
    """A and B of state_jacobians equal central differences of state_derivative."""
    rng = np.random.default_rng(19)
    h = 1e-6
    for _ in range(20):
        x = _random_state(rng, theta_max=1.3, rate_max=3.0)
        torque = rng.uniform(-0.5, 0.5, 3)
        a, b = state_jacobians(x, PARAMS)
        a_fd = np.zeros((6, 6))
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = h
            a_fd[:, j] = (state_derivative(x + dx, torque, PARAMS)
                          - state_derivative(x - dx, torque, PARAMS)) / (2 * h)
        b_fd = np.zeros((6, 3))
        for j in range(3):
            du = np.zeros(3)
            du[j] = h
            b_fd[:, j] = (state_derivative(x, torque + du, PARAMS)
                          - state_derivative(x, torque - du, PARAMS)) / (2 * h)
        scale = max(1.0, np.max(np.abs(a_fd)))
        np.testing.assert_allclose(a, a_fd, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(b, b_fd, rtol=1e-7, atol=1e-6)


@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_plant_rejects_non_finite_state(bad):
    """A non-finite initial state is refused, at construction and at reset."""
    x0 = np.zeros(6)
    x0[1] = bad
    with pytest.raises(ValueError, match='initial state must be 6 finite'):
        QuadrotorPlant(PARAMS, x0=x0)
    plant = QuadrotorPlant(PARAMS)
    with pytest.raises(ValueError, match='initial state must be 6 finite'):
        plant.reset(x0)


def test_plant_rejects_wrong_state_shape():
    """A state that is not 6 numbers is refused."""
    with pytest.raises(ValueError, match='initial state must be 6'):
        QuadrotorPlant(PARAMS, x0=np.zeros(5))


@pytest.mark.parametrize('torque', [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0]])
def test_plant_rejects_bad_torque(torque):
    """Non-finite or wrongly sized torque is refused and the state is left untouched."""
    plant = QuadrotorPlant(PARAMS, x0=[0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match='torque must be 3 finite'):
        plant.step(torque, 0.01)
    assert plant.state[0] == 0.1
    assert plant.time == 0.0


@pytest.mark.parametrize('dt', [0.0, -0.01, np.nan, np.inf])
def test_plant_rejects_bad_dt(dt):
    """Refuse dt <= 0 or non-finite."""
    plant = QuadrotorPlant(PARAMS)
    with pytest.raises(ValueError, match='dt must be > 0'):
        plant.step(np.zeros(3), dt)


@pytest.mark.parametrize('max_substep', [0.0, -1e-3, np.nan])
def test_plant_rejects_bad_max_substep(max_substep):
    """max_substep <= 0 or NaN is refused."""
    with pytest.raises(ValueError, match='max_substep must be > 0'):
        QuadrotorPlant(PARAMS, max_substep=max_substep)


@pytest.mark.parametrize('name', ['ixx', 'iyy', 'izz', 'mass', 'arm_length', 'gravity'])
@pytest.mark.parametrize('value', [-1e-3, 0.0, np.nan, np.inf])
def test_params_reject_non_positive_or_non_finite(name, value):
    """Negative, zero or non-finite physical parameters are refused, naming the field."""
    with pytest.raises(ValueError, match=f'quadrotor parameter {name} must be finite and > 0'):
        QuadrotorParams(**{name: value})
    with pytest.raises(ValueError, match=f'quadrotor parameter {name}'):
        PARAMS.replace(**{name: value})


def test_params_replace_unknown_and_known_names():
    """replace() refuses unknown names and copies the rest."""
    with pytest.raises(ValueError, match=r"unknown quadrotor parameter\(s\): \['ixy'\]"):
        PARAMS.replace(ixy=1.0)
    changed = PARAMS.replace(izz=0.02)
    assert changed.izz == 0.02
    assert changed.ixx == PARAMS.ixx
    assert PARAMS.izz == 1.7e-2
    np.testing.assert_array_equal(changed.inertia, [PARAMS.ixx, PARAMS.iyy, 0.02])
