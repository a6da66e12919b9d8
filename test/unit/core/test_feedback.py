"""
Tests of flmpc_ros.core.feedback against independent references.

N and M are checked against finite differences along the exact plant ODE, and
the whole law against the linear target system: the nonlinear plant with the
FL law evaluated inside the integrator must follow z' = A z + B v.
"""

from flmpc_ros.core.feedback import FeedbackLinearization
from flmpc_ros.core.model import euler_rate_matrix, QuadrotorParams, state_derivative
import numpy as np
import pytest
from scipy.integrate import solve_ivp

PARAMS = QuadrotorParams()
GAINS = np.array([1.414, 1.414, 1.414])


def _target_matrices(gains):
    """Return A and B of z_i'' = -z_i - k_i z_i' + v_i, typed from the paper's linearized axes."""
    a = np.zeros((6, 6))
    b = np.zeros((6, 3))
    for i, k in enumerate(gains):
        a[2 * i, 2 * i + 1] = 1.0
        a[2 * i + 1, 2 * i] = -1.0
        a[2 * i + 1, 2 * i + 1] = -k
        b[2 * i + 1, i] = 1.0
    return a, b


def _random_state(rng, theta_max=0.6, rate_max=1.0):
    """Return a random plant state (phi, theta, psi, p, q, r)."""
    angles = np.array([rng.uniform(-np.pi, np.pi), rng.uniform(-theta_max, theta_max),
                       rng.uniform(-np.pi, np.pi)])
    return np.concatenate((angles, rng.uniform(-rate_max, rate_max, 3)))


def _flow(x0, torque, t, params=PARAMS):
    """Return the exact plant state at time t (may be negative) under constant torque."""
    if t == 0.0:
        return np.array(x0, dtype=float)
    sol = solve_ivp(lambda _, x: state_derivative(x, torque, params), (0.0, t), x0,
                    method='DOP853', rtol=1e-13, atol=1e-14)
    assert sol.success
    return sol.y[:, -1]


def _euler_dot(x):
    """Omega_dot = W(phi, theta) omega for a plant state."""
    return euler_rate_matrix(x[0], x[1]) @ x[3:6]


def test_to_z_to_x_round_trip():
    """to_x(to_z(x)) = x and to_z(to_x(z)) = z at random states, single and batched."""
    rng = np.random.default_rng(21)
    fl = FeedbackLinearization(PARAMS, GAINS)
    xs = np.array([_random_state(rng, theta_max=1.4, rate_max=3.0) for _ in range(50)])
    zs = fl.to_z(xs)
    assert zs.shape == (50, 6)
    np.testing.assert_allclose(fl.to_x(zs), xs, rtol=0, atol=1e-12)
    for x, z in zip(xs[:5], zs[:5]):
        np.testing.assert_allclose(fl.to_z(x), z, rtol=0, atol=1e-15)
        np.testing.assert_allclose(fl.to_x(fl.to_z(x)), x, rtol=0, atol=1e-12)
        expected = np.array([x[0], _euler_dot(x)[0], x[1], _euler_dot(x)[1],
                             x[2], _euler_dot(x)[2]])
        np.testing.assert_allclose(z, expected, rtol=1e-14, atol=1e-14)
    z_random = np.column_stack([rng.uniform(-1.4, 1.4, 50) if i % 2 == 0
                                else rng.uniform(-3.0, 3.0, 50) for i in range(6)])
    np.testing.assert_allclose(fl.to_z(fl.to_x(z_random)), z_random, rtol=0, atol=1e-11)


def test_n_and_m_match_finite_differences_along_the_plant():
    """d/dt (W omega) along the exact ODE equals f + M u, f = N - (Omega + k Omega_dot)."""
    rng = np.random.default_rng(22)
    gains = np.array([1.414, 0.8, 2.5])
    fl = FeedbackLinearization(PARAMS, gains)
    h = 1e-4
    for _ in range(6):
        x = _random_state(rng, theta_max=1.2, rate_max=2.0)
        torque = rng.uniform(-0.05, 0.05, 3)
        euler_ddot = (_euler_dot(_flow(x, torque, h))
                      - _euler_dot(_flow(x, torque, -h))) / (2 * h)
        z = fl.to_z(x)
        n, m = fl.n_and_m(z)
        f = n - (z[0::2] + gains * z[1::2])
        u = torque / PARAMS.inertia
        np.testing.assert_allclose(f + m @ u, euler_ddot, rtol=1e-6, atol=1e-6)
        # M: the change of Omega_ddot per unit change of each u_j.
        m_fd = np.zeros((3, 3))
        for j in range(3):
            du = np.zeros(3)
            du[j] = 1.0
            bumped = torque + du * PARAMS.inertia
            euler_ddot_j = (_euler_dot(_flow(x, bumped, h))
                            - _euler_dot(_flow(x, bumped, -h))) / (2 * h)
            m_fd[:, j] = euler_ddot_j - euler_ddot
        np.testing.assert_allclose(m, m_fd, rtol=1e-5, atol=1e-5)


def test_z_derivative_along_plant_is_target_system_with_virtual_input():
    """dz/dt along the exact ODE equals A z + B v with v = virtual_input(z, U)."""
    rng = np.random.default_rng(23)
    gains = np.array([1.0, 1.414, 3.0])
    fl = FeedbackLinearization(PARAMS, gains)
    a, b = _target_matrices(gains)
    h = 1e-4
    for _ in range(6):
        x = _random_state(rng, theta_max=1.2, rate_max=2.0)
        torque = rng.uniform(-0.05, 0.05, 3)
        z_dot = (fl.to_z(_flow(x, torque, h)) - fl.to_z(_flow(x, torque, -h))) / (2 * h)
        z = fl.to_z(x)
        v = fl.virtual_input(z, torque)
        np.testing.assert_allclose(a @ z + b @ v, z_dot, rtol=1e-6, atol=1e-6)


def test_torque_and_virtual_input_are_inverse():
    """virtual_input(z, torque(z, v)) = v and torque(z, virtual_input(z, U)) = U."""
    rng = np.random.default_rng(24)
    fl = FeedbackLinearization(PARAMS, GAINS)
    xs = np.array([_random_state(rng, theta_max=1.3, rate_max=3.0) for _ in range(40)])
    zs = fl.to_z(xs)
    vs = rng.uniform(-5.0, 5.0, (40, 3))
    torques = fl.torque(zs, vs)
    assert torques.shape == (40, 3)
    np.testing.assert_allclose(fl.virtual_input(zs, torques), vs, rtol=1e-9, atol=1e-9)
    us = rng.uniform(-0.2, 0.2, (40, 3))
    np.testing.assert_allclose(fl.torque(zs, fl.virtual_input(zs, us)), us,
                               rtol=1e-9, atol=1e-11)
    for z, v, torque in zip(zs[:5], vs[:5], torques[:5]):
        np.testing.assert_allclose(fl.torque(z, v), torque, rtol=1e-12, atol=1e-14)


def test_torque_is_inertia_times_m_inverse_of_v_minus_n():
    """torque(z, v) solves M (U / I) = v - N, checked with a linear solve."""
    rng = np.random.default_rng(25)
    fl = FeedbackLinearization(PARAMS, GAINS)
    for _ in range(10):
        z = fl.to_z(_random_state(rng, theta_max=1.3, rate_max=3.0))
        v = rng.uniform(-3.0, 3.0, 3)
        n, m = fl.n_and_m(z)
        np.testing.assert_allclose(m, euler_rate_matrix(z[0], z[2]), rtol=0, atol=0)
        expected = PARAMS.inertia * np.linalg.solve(m, v - n)
        np.testing.assert_allclose(fl.torque(z, v), expected, rtol=1e-9, atol=1e-12)


def _virtual_input_signal(rng):
    """Return a smooth v(t): per axis, three sines of random amplitude and phase."""
    amplitudes = rng.uniform(0.05, 0.3, (3, 3))
    omegas = rng.uniform(0.5, 6.0, (3, 3))
    phases = rng.uniform(0.0, 2 * np.pi, (3, 3))

    def v(t):
        return np.sum(amplitudes * np.sin(omegas * t + phases), axis=1)

    return v


def test_closed_loop_plant_follows_linear_target_system():
    """Plant + FL law inside the integrator follows z' = A z + B v(t) to 1e-6 over 2 s."""
    rng = np.random.default_rng(26)
    t_end = 2.0
    t_eval = np.linspace(0.0, t_end, 401)
    for trial in range(6):
        params = PARAMS if trial % 2 == 0 else QuadrotorParams(
            ixx=rng.uniform(5e-3, 2e-2), iyy=rng.uniform(5e-3, 2e-2), izz=rng.uniform(1e-2, 3e-2))
        gains = GAINS if trial < 3 else rng.uniform(0.5, 3.0, 3)
        fl = FeedbackLinearization(params, gains)
        a, b = _target_matrices(gains)
        v = _virtual_input_signal(rng)
        x0 = _random_state(rng, theta_max=0.6, rate_max=1.0)
        z0 = fl.to_z(x0)

        def closed_loop(t, x, fl=fl, v=v, params=params):
            torque = fl.torque(fl.to_z(x), v(t))
            return state_derivative(x, torque, params)

        def target(t, z, a=a, b=b, v=v):
            return a @ z + b @ v(t)

        plant = solve_ivp(closed_loop, (0.0, t_end), x0, method='DOP853', t_eval=t_eval,
                          rtol=1e-11, atol=1e-12)
        linear = solve_ivp(target, (0.0, t_end), z0, method='DOP853', t_eval=t_eval,
                           rtol=1e-11, atol=1e-12)
        assert plant.success and linear.success
        theta = plant.y[1]
        assert np.max(np.abs(theta)) < fl.theta_guard - 0.1, 'guard must not act in this test'
        z_plant = fl.to_z(plant.y.T)
        error = np.max(np.abs(z_plant - linear.y.T))
        assert error < 1e-6, f'trial {trial}: max |z - z_lin| = {error:.3e}'
        # Not vacuous: a law that ignores f and takes M = I misses the target by far.
        naive = solve_ivp(
            lambda t, x, fl=fl, v=v, params=params: state_derivative(
                x, params.inertia * (v(t) - fl.to_z(x)[0::2] - fl.gains * fl.to_z(x)[1::2]),
                params),
            (0.0, t_end), x0, method='DOP853', t_eval=t_eval, rtol=1e-9, atol=1e-10)
        assert np.max(np.abs(fl.to_z(naive.y.T) - linear.y.T)) > 1e-3


GUARD_ANGLES_DEG = [89.9, -89.9, 90.0, 95.0, 180.0, -90.0]


@pytest.mark.parametrize('theta_deg', GUARD_ANGLES_DEG)
def test_saturate_guard_keeps_law_finite(theta_deg):
    """In 'saturate' mode N, M, torque and to_z stay finite near and past 90 deg."""
    rng = np.random.default_rng(27)
    fl = FeedbackLinearization(PARAMS, GAINS, theta_guard_rad=np.deg2rad(85.0),
                               guard_mode='saturate')
    theta = np.deg2rad(theta_deg)
    z = np.array([0.3, 0.5, theta, -0.4, 1.0, 0.7])
    x = np.array([0.3, theta, 1.0, 0.2, -0.5, 0.8])
    with np.errstate(all='raise'):
        n, m = fl.n_and_m(z)
        torque = fl.torque(z, rng.uniform(-1.0, 1.0, 3))
        v = fl.virtual_input(z, np.array([0.01, -0.02, 0.03]))
        z_of_x = fl.to_z(x)
        guarded, acted = fl.guarded_theta(theta)
    for value in (n, m, torque, v, z_of_x):
        assert np.all(np.isfinite(value))
    assert acted is True
    assert abs(float(guarded)) == pytest.approx(np.deg2rad(85.0))
    assert np.sign(float(guarded)) == np.sign(theta)
    np.testing.assert_allclose(m, euler_rate_matrix(0.3, np.sign(theta) * np.deg2rad(85.0)),
                               rtol=1e-12)


def test_saturate_guard_batched_and_below_guard():
    """The guard flag is set for a batch with one angle beyond it, clear for none."""
    fl = FeedbackLinearization(PARAMS, GAINS, theta_guard_rad=np.deg2rad(85.0))
    theta = np.deg2rad([0.0, 84.0, -84.9, 91.0])
    guarded, acted = fl.guarded_theta(theta)
    assert acted is True
    np.testing.assert_allclose(guarded, np.deg2rad([0.0, 84.0, -84.9, 85.0]))
    guarded, acted = fl.guarded_theta(theta[:3])
    assert acted is False
    np.testing.assert_array_equal(guarded, theta[:3])
    zs = np.zeros((4, 6))
    zs[:, 2] = theta
    zs[:, 1] = 0.3
    with np.errstate(all='raise'):
        n, m = fl.n_and_m(zs)
    assert n.shape == (4, 3)
    assert m.shape == (4, 3, 3)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(m))


@pytest.mark.parametrize('theta_deg', GUARD_ANGLES_DEG)
def test_fail_guard_raises(theta_deg):
    """In 'fail' mode every entry point raises a ValueError mentioning theta."""
    fl = FeedbackLinearization(PARAMS, GAINS, theta_guard_rad=np.deg2rad(85.0),
                               guard_mode='fail')
    theta = np.deg2rad(theta_deg)
    z = np.array([0.3, 0.5, theta, -0.4, 1.0, 0.7])
    x = np.array([0.3, theta, 1.0, 0.2, -0.5, 0.8])
    with pytest.raises(ValueError, match='theta'):
        fl.n_and_m(z)
    with pytest.raises(ValueError, match='theta'):
        fl.torque(z, np.zeros(3))
    with pytest.raises(ValueError, match='theta'):
        fl.virtual_input(z, np.zeros(3))
    with pytest.raises(ValueError, match='theta'):
        fl.to_z(x)
    with pytest.raises(ValueError, match='theta'):
        fl.guarded_theta(theta)


def test_fail_guard_allows_angles_inside():
    """In 'fail' mode angles inside the guard work normally."""
    fl = FeedbackLinearization(PARAMS, GAINS, theta_guard_rad=np.deg2rad(85.0),
                               guard_mode='fail')
    z = np.array([0.3, 0.5, np.deg2rad(84.0), -0.4, 1.0, 0.7])
    n, m = fl.n_and_m(z)
    assert np.all(np.isfinite(n)) and np.all(np.isfinite(m))
    assert fl.guarded_theta(np.deg2rad(-84.0))[1] is False


@pytest.mark.parametrize('gains', [
    [1.0, 1.0],
    [1.0, 1.0, 1.0, 1.0],
    [0.0, 1.0, 1.0],
    [1.0, -1.0, 1.0],
    [1.0, np.nan, 1.0],
    [np.inf, 1.0, 1.0],
])
def test_bad_gains_rejected(gains):
    """Gains that are not three finite positive numbers are refused."""
    with pytest.raises(ValueError, match='fl_gains'):
        FeedbackLinearization(PARAMS, gains)


@pytest.mark.parametrize('guard', [0.0, -0.1, np.pi / 2, 2.0, np.nan])
def test_bad_guard_angle_rejected(guard):
    """A guard angle outside (0, 90) deg is refused."""
    with pytest.raises(ValueError, match='theta guard'):
        FeedbackLinearization(PARAMS, GAINS, theta_guard_rad=guard)


@pytest.mark.parametrize('mode', ['clip', 'SATURATE', '', None])
def test_bad_guard_mode_rejected(mode):
    """An unknown guard mode is refused."""
    with pytest.raises(ValueError, match='theta_guard_mode'):
        FeedbackLinearization(PARAMS, GAINS, guard_mode=mode)
