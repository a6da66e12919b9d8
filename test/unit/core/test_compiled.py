"""
Tests of the numba kernels of flmpc_ros.core.compiled's users.

Each kernel is compiled where the pinned environment says, equals its own Python
source run interpreted, and equals an independent numpy/scipy reference.
"""

import json
import os
from pathlib import Path
import subprocess
import sys

from flmpc_ros.core.compiled import COMPILED
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.controllers.kernels import (
    _product_loops, box_bounds_kernel, box_qp_kernel, condense_kernel, exact_rows_kernel,
    flmpc_qp_kernel, free_response_kernel, horizon_maps_kernel, paper_boxes_kernel,
    plan_cost_kernel, product_into, qp_data_sane_kernel, setpoint_kernel, step_outputs_kernel,
    torque_command_kernel)
from flmpc_ros.core.controllers.mpc import FLMPC
from flmpc_ros.core.controllers.qp import gather_kernel, solution_kernel
from flmpc_ros.core.feedback import FeedbackLinearization, fl_maps_kernel
from flmpc_ros.core.model import (
    affine_model_kernel, body_rates, dynamics_coefficients, QuadrotorPlant, state_derivative,
    state_jacobians)
import numpy as np
import pytest
from scipy.linalg import expm

KERNELS = (fl_maps_kernel, exact_rows_kernel, paper_boxes_kernel, box_bounds_kernel,
           condense_kernel, affine_model_kernel, qp_data_sane_kernel, plan_cost_kernel,
           gather_kernel, torque_command_kernel, free_response_kernel, setpoint_kernel,
           horizon_maps_kernel, flmpc_qp_kernel, box_qp_kernel, step_outputs_kernel,
           solution_kernel)
PARAMS = load_quadrotor_params()
SETTINGS = load_controller_settings()
REPO = Path(__file__).resolve().parents[3]


def interpreted(kernel):
    """Return the kernel's own Python function (numba keeps it as ``py_func``)."""
    return getattr(kernel, 'py_func', kernel)


def test_kernels_are_compiled_in_the_pinned_environment():
    """requirements.txt pins numba: docs/performance.md's figures assume compiled kernels."""
    if os.environ.get('FLMPC_NO_JIT'):
        pytest.skip('FLMPC_NO_JIT is set')
    assert COMPILED
    for kernel in KERNELS:
        assert hasattr(kernel, 'py_func'), kernel


@pytest.mark.skipif(not COMPILED, reason='numba is not in use')
def test_compiled_arithmetic_never_raises():
    """error_model='numpy': 0/0 inside a kernel is NaN (caught by the finiteness checks)."""
    torque, next_input = np.empty(3), np.empty(3)
    torque_command_kernel(np.zeros(3), np.zeros(30), np.zeros(3), np.eye(3), np.eye(3),
                          np.zeros(3), -np.ones(3), np.ones(3), torque, next_input)
    assert np.isnan(next_input).all()


def random_states(rng, count):
    states = rng.uniform(-1.0, 1.0, (count, 6))
    states[:, 2] = rng.uniform(-1.4, 1.4, count)  # theta, some beyond the 85 deg guard
    return states


def test_fl_maps_compiled_equals_interpreted():
    rng = np.random.default_rng(3)
    states = random_states(rng, 40)
    args = (1.4835, np.array([2.0, 3.0, 4.0]), (0.1, -0.2, 0.3))
    outputs = []
    for run in (fl_maps_kernel, interpreted(fl_maps_kernel)):
        n, m, m_inv = np.empty((40, 3)), np.empty((40, 3, 3)), np.empty((40, 3, 3))
        run(states, *args, n, m, m_inv)
        outputs.append((n, m, m_inv))
    for compiled, plain in zip(*outputs):
        np.testing.assert_allclose(compiled, plain, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize('run', [horizon_maps_kernel, interpreted(horizon_maps_kernel)])
def test_horizon_maps_at_the_states_of_the_shifted_plan(run):
    fl = FeedbackLinearization(PARAMS, SETTINGS['fl_gains'])
    rng = np.random.default_rng(12)
    horizon, n_dv = 4, 6
    z, free = rng.normal(size=6) * 0.3, rng.normal(size=6 * horizon) * 0.3
    h_shifted, plan = rng.normal(size=(6 * horizon, n_dv)) * 0.1, rng.normal(size=n_dv)
    states = np.empty((horizon + 1, 6))
    n, m, m_inv = np.empty((horizon + 1, 3)), np.empty((horizon + 1, 3, 3)), \
        np.empty((horizon + 1, 3, 3))
    run(z, free, h_shifted, plan, states, fl.theta_guard, fl.gains, fl.coupling, n, m, m_inv)
    expected = np.vstack((z, (free + h_shifted @ plan).reshape(horizon, 6)))
    np.testing.assert_allclose(states, expected, rtol=1e-13, atol=1e-14)
    for got, want in zip((n, m, m_inv), fl.maps(expected, strict=False)[:3]):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)


def test_affine_model_equals_jacobians_and_eq5():
    """[A | B | f] of the kernel: A, B as finite-differenced elsewhere; f = eq. 5."""
    rng = np.random.default_rng(4)
    coefficients = dynamics_coefficients(PARAMS.inertia)
    for x in random_states(rng, 20):
        torque = rng.uniform(-0.5, 0.5, 3)
        out = np.zeros((6, 10))
        affine_model_kernel(x, torque, coefficients, out)
        a, b = state_jacobians(x, PARAMS)
        np.testing.assert_allclose(out[:, :6], a, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(out[:, 6:9], b, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(out[:, 9], state_derivative(x, torque, PARAMS),
                                   rtol=1e-13, atol=1e-13)
        plain = np.zeros((6, 10))
        interpreted(affine_model_kernel)(x, torque, coefficients, plain)
        np.testing.assert_allclose(out, plain, rtol=1e-13, atol=1e-13)


def test_condense_kernel_matches_numpy_prediction_matrices():
    """H from lagged step responses (explicit blocks), drift sums, H'QH + R."""
    horizon, nc = 10, 4
    rng = np.random.default_rng(5)
    out = np.zeros((6, 10))
    affine_model_kernel(random_states(rng, 1)[0], rng.uniform(-0.3, 0.3, 3),
                        dynamics_coefficients(PARAMS.inertia), out)
    augmented = np.zeros((10, 10))
    augmented[:6] = out
    phi = expm(augmented * 0.01)
    ad, bd, drift = phi[:6, :6], phi[:6, 6:9], phi[:6, 9]
    partial = np.cumsum([np.linalg.matrix_power(ad, t) for t in range(horizon)], axis=0)
    step_responses = partial @ bd
    h_ref = np.block([[step_responses[i - j] if j <= i else np.zeros((6, 3))
                       for j in range(nc)] for i in range(horizon)])
    q_bar, r_bar = rng.uniform(0.5, 2.0, 6 * horizon), rng.uniform(0.1, 1.0, 3 * nc)
    rows_lo, rows_hi = 3 * nc, 3 * nc + 3 * horizon
    h, drift_response = np.zeros_like(h_ref), np.zeros(6 * horizon)
    weighted, hessian = np.zeros((3 * nc, 6 * horizon)), np.zeros((3 * nc + 3, 3 * nc + 3))
    a = np.zeros((3 * nc + 6 * horizon + 3, 3 * nc + 3))
    condense_kernel(phi, q_bar, r_bar, h, drift_response, weighted, hessian, a, rows_lo, rows_hi)
    np.testing.assert_allclose(h, h_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(drift_response, (partial @ drift).ravel(), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(weighted, h_ref.T * q_bar, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(hessian[:3 * nc, :3 * nc],
                               h_ref.T @ np.diag(q_bar) @ h_ref + np.diag(r_bar),
                               rtol=1e-12, atol=1e-14)
    rate_rows = h_ref.reshape(horizon, 6, 3 * nc)[:, 3:6, :].reshape(3 * horizon, 3 * nc)
    np.testing.assert_allclose(a[rows_lo:rows_hi, :3 * nc], rate_rows, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(a[rows_hi:rows_hi + 3 * horizon, :3 * nc], rate_rows,
                               rtol=1e-12, atol=1e-15)
    assert not hessian[3 * nc:].any() and not a[:rows_lo].any()  # nothing else touched


def test_small_products_both_ways_equal_matmul():
    """product_into: numpy from Python, its loops inside kernels (condense_kernel's)."""
    rng = np.random.default_rng(11)
    a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 10))[:, 3:7]  # b not contiguous
    for run in (product_into, _product_loops):
        out = np.empty((6, 4))
        run(a, b, out)
        np.testing.assert_allclose(out, a @ b, rtol=1e-14, atol=1e-15)


def test_exact_rows_match_block_formula():
    """A's blocks are tril x M^-1[k+j] and M^-1[k+i] H_rates[i]; bounds as in eq. 30-31."""
    rng = np.random.default_rng(6)
    nc, horizon, n_dv = 3, 5, 9
    m_inv_in, m_inv_rate = rng.normal(size=(nc, 3, 3)), rng.normal(size=(horizon, 3, 3))
    n_in, prev_input = rng.normal(size=(nc, 3)), rng.normal(size=3)
    euler_rates, h_rates = rng.normal(size=(horizon, 3)), rng.normal(size=(horizon, 3, n_dv))
    bounds = np.array([[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], [-4.0, -5.0, -6.0], [4, 5, 6]])
    rows_lo = 3 * nc
    results = []
    for run in (exact_rows_kernel, interpreted(exact_rows_kernel)):
        a = np.zeros((3 * nc + 3 * horizon, n_dv))
        lower, upper = np.zeros(len(a)), np.zeros(len(a))
        run(m_inv_in, n_in, m_inv_rate, prev_input, euler_rates, h_rates, bounds, a,
            lower, upper, rows_lo, rows_lo)
        results.append((a, lower, upper))
    a_ref = np.zeros((3 * nc + 3 * horizon, n_dv))
    a_ref[:rows_lo] = np.block([[m_inv_in[j] if col <= j else np.zeros((3, 3))
                                 for col in range(nc)] for j in range(nc)])
    a_ref[rows_lo:] = np.vstack([m_inv_rate[i] @ h_rates[i] for i in range(horizon)])
    offset = np.concatenate([m_inv_in[j] @ (prev_input - n_in[j]) for j in range(nc)])
    rate_offset = np.concatenate([m_inv_rate[i] @ euler_rates[i] for i in range(horizon)])
    lower_ref = np.concatenate((np.tile(bounds[0], nc) - offset,
                                np.tile(bounds[2], horizon) - rate_offset))
    upper_ref = np.concatenate((np.tile(bounds[1], nc) - offset,
                                np.tile(bounds[3], horizon) - rate_offset))
    for a, lower, upper in results:
        np.testing.assert_allclose(a, a_ref, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(lower, lower_ref, rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(upper, upper_ref, rtol=1e-13, atol=1e-14)


def test_paper_and_box_bounds_match_numpy():
    rng = np.random.default_rng(7)
    nc, horizon = 3, 5
    m_in, m_rate = rng.normal(size=(nc, 3, 3)), rng.normal(size=(horizon, 3, 3))
    n_in, prev_input, rates = rng.normal(size=(nc, 3)), rng.normal(size=3), \
        rng.normal(size=(horizon, 3))
    bounds = np.array([[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], [-4.0, -5.0, -6.0], [4, 5, 6]])
    size = 3 * nc + 3 * horizon
    for run in (paper_boxes_kernel, interpreted(paper_boxes_kernel)):
        lower, upper = np.zeros(size), np.zeros(size)
        run(m_in, n_in, m_rate, prev_input, rates, bounds, lower, upper, 3 * nc, 3 * nc)
        v_a, v_b = m_in @ bounds[0] + n_in, m_in @ bounds[1] + n_in
        r_a, r_b = m_rate @ bounds[2], m_rate @ bounds[3]
        np.testing.assert_allclose(lower, np.concatenate(
            ((np.minimum(v_a, v_b) - prev_input).ravel(), (np.minimum(r_a, r_b) - rates).ravel())),
            rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(upper, np.concatenate(
            ((np.maximum(v_a, v_b) - prev_input).ravel(), (np.maximum(r_a, r_b) - rates).ravel())),
            rtol=1e-13, atol=1e-14)
    for run in (box_bounds_kernel, interpreted(box_bounds_kernel)):
        lower, upper = np.zeros(size), np.zeros(size)
        run(prev_input, rates, bounds, nc, lower, upper, 3 * nc, 3 * nc)
        np.testing.assert_array_equal(lower, np.concatenate(
            (np.tile(bounds[0] - prev_input, nc), (bounds[2] - rates).ravel())))
        np.testing.assert_array_equal(upper, np.concatenate(
            (np.tile(bounds[1] - prev_input, nc), (bounds[3] - rates).ravel())))


@pytest.mark.parametrize('run', [qp_data_sane_kernel, interpreted(qp_data_sane_kernel)])
def test_qp_data_check_refuses_each_kind_of_bad_data(run):
    q, lower, upper = np.ones(4), -np.ones(6), np.ones(6)
    assert run(q, lower, upper, 1e30, 1e20)
    lower[2] = -1e30  # an infinite bound as OSQP writes it is fine
    assert run(q, lower, upper, 1e30, 1e20)
    for array, index, value in ((q, 1, np.nan), (q, 0, 1e21), (q, 3, -np.inf),
                                (lower, 4, np.nan), (upper, 0, np.nan), (lower, 1, 2.0),
                                (lower, 5, -1e31), (upper, 5, 1e31), (upper, 2, np.inf)):
        saved = array[index]
        array[index] = value
        assert not run(q, lower, upper, 1e30, 1e20), (index, value)
        array[index] = saved


def test_plan_cost_and_gather_match_numpy():
    rng = np.random.default_rng(8)
    h, plan, free_error = rng.normal(size=(12, 6)), rng.normal(size=6), rng.normal(size=12)
    q_bar, r_bar = rng.uniform(0, 2, 12), rng.uniform(0, 1, 6)
    error = free_error + h @ plan
    expected = error @ (q_bar * error) + plan @ (r_bar * plan)
    for run in (plan_cost_kernel, interpreted(plan_cost_kernel)):
        response = np.empty(12)
        cost = run(h, plan, free_error, q_bar, r_bar, response)
        assert cost == pytest.approx(expected, rel=1e-13)
        np.testing.assert_allclose(response, h @ plan, rtol=1e-13, atol=1e-14)
    dense = rng.normal(size=(7, 5))
    rows, cols = np.nonzero(rng.uniform(size=(7, 5)) > 0.5)
    for run in (gather_kernel, interpreted(gather_kernel)):
        out = np.empty(rows.size)
        run(dense, rows, cols, out)
        np.testing.assert_array_equal(out, dense[rows, cols])


@pytest.mark.parametrize('run', [solution_kernel, interpreted(solution_kernel)])
def test_solution_check_and_warm_start(run):
    """The check is x'x finite (an overflow is no solution either); sense = 1 where y != 0."""
    y = np.array([0.0, 2.5, -1e-300, 0.0, -0.0, 7.0])
    sense = np.full(6, 9, dtype=np.int32)
    assert run(np.array([1.0, -2.0, 1e150]), y, sense)
    np.testing.assert_array_equal(sense, (y != 0.0).astype(np.int32))
    for bad in (1e155, np.nan, -np.inf):  # 1e155**2 overflows
        assert not run(np.array([1.0, bad, 0.0]), y, sense)


@pytest.mark.parametrize('run', [torque_command_kernel, interpreted(torque_command_kernel)])
def test_torque_command_is_the_fl_maps_clamped(run):
    """U = I M^-1 (v - N) clamped, v[k] = N + M U / I (FeedbackLinearization's own maps)."""
    fl = FeedbackLinearization(PARAMS, SETTINGS['fl_gains'])
    rng = np.random.default_rng(9)
    low, high = SETTINGS['torque_min'], SETTINGS['torque_max']
    for z in random_states(rng, 30):
        n, m, m_inv, _ = fl.maps(z, strict=False)
        prev_input, plan = rng.normal(size=3) * 30, rng.normal(size=30)
        torque, next_input = np.empty(3), np.empty(3)
        assert run(prev_input, plan, n, m, m_inv, PARAMS.inertia, low, high, torque,
                   next_input)
        unclamped = fl.torque(z, prev_input + plan[:3])  # guard_mode saturate: never raises
        np.testing.assert_allclose(torque, np.clip(unclamped, low, high), rtol=1e-12,
                                   atol=1e-14)
        np.testing.assert_allclose(next_input, n + m @ (torque / PARAMS.inertia), rtol=1e-12,
                                   atol=1e-12)
    torque = np.empty(3)
    assert not run(np.array([np.nan, 0, 0]), np.zeros(30), n, m, m_inv, PARAMS.inertia,
                   low, high, torque, np.empty(3))
    np.testing.assert_array_equal(torque, np.clip(np.zeros(3), low, high))


@pytest.mark.parametrize('run', [free_response_kernel, interpreted(free_response_kernel)])
def test_free_response_and_gradient_match_numpy(run):
    rng = np.random.default_rng(10)
    horizon, n, n_dv = 5, 6, 9
    current, previous, desired = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n)
    p_free, i_bar = rng.normal(size=(horizon * n, n)), np.tile(np.eye(n), (horizon, 1))
    drift, weighted_h = rng.normal(size=horizon * n), rng.normal(size=(n_dv, horizon * n))
    free, free_error, q = np.empty(horizon * n), np.empty(horizon * n), np.empty(n_dv)
    run(current, previous, p_free, i_bar, drift, desired, weighted_h, free, free_error, q)
    expected = p_free @ (current - previous) + i_bar @ current + drift
    np.testing.assert_allclose(free, expected, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(free_error, expected - np.tile(desired, horizon), rtol=1e-13,
                               atol=1e-13)
    np.testing.assert_allclose(q, weighted_h @ (expected - np.tile(desired, horizon)),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('run', [setpoint_kernel, interpreted(setpoint_kernel)])
def test_setpoint_is_the_predicted_attitude_and_rates_made_safe(run):
    """FLMPC: z at k+1 -> (phi, theta, psi), W^-1 Omega_dot (theta guarded); else x."""
    rng = np.random.default_rng(11)
    low, high, guard = -np.full(3, 1.5), np.full(3, 1.5), np.deg2rad(85.0)
    measured = rng.normal(size=6)
    for _ in range(20):
        free, response = rng.normal(size=12), rng.normal(size=12)
        z = free[:6] + response[:6]
        attitude, rates = np.empty(3), np.empty(3)
        run(free, response, measured, True, guard, low, high, attitude, rates)
        theta = np.clip(z[2], -guard, guard)
        expected = body_rates(z[0], theta, z[1], z[3], z[5], np.sin, np.cos)
        np.testing.assert_allclose(attitude, z[0::2], rtol=1e-14)
        np.testing.assert_allclose(rates, np.clip(expected, low, high), rtol=1e-13, atol=1e-15)
        run(free, response, measured, False, 0.0, low, high, attitude, rates)
        np.testing.assert_allclose(attitude, z[0:3], rtol=1e-14)
        np.testing.assert_allclose(rates, np.clip(z[3:6], low, high), rtol=1e-14)
    free[1], free[3] = np.nan, np.inf  # attitude finite, rates not (Euler form)
    run(free, response, measured, True, guard, low, high, attitude, rates)
    np.testing.assert_array_equal(rates, np.zeros(3))
    assert np.all(np.isfinite(attitude))
    free[0] = np.nan  # attitude not finite: the measured one
    run(free, response, measured, False, 0.0, low, high, attitude, rates)
    np.testing.assert_array_equal(attitude, measured[0:3])


def test_warmed_up_controller_steps_like_a_fresh_one():
    """make_controller's warm-up uses a throw-away copy: the returned controller is fresh."""
    state, reference = np.array([0.1, -0.05, 0.2, 0.1, 0.0, -0.1]), np.array([0.3, 0.2, 0.1])
    warmed = make_controller('flmpc', SETTINGS, PARAMS)
    fresh = FLMPC(SETTINGS, PARAMS)
    for _ in range(3):
        torque_warmed, _ = warmed.step(state, reference)
        torque_fresh, _ = fresh.step(state, reference)
        np.testing.assert_array_equal(torque_warmed, torque_fresh)


def _controller_mid_run(name, overrides, steps=15):
    """Return a controller after ``steps`` case-2 steps on the plant, and the next state."""
    settings = load_controller_settings(overrides={'controller_type': name, **overrides})
    controller, plant = make_controller(name, settings, PARAMS), QuadrotorPlant(PARAMS)
    reference = np.array([0.2, 0.8, 1.3])
    for _ in range(steps):
        torque, _ = controller.step(plant.state, reference)
        plant.step(torque, settings['ts'])
    return controller, plant.state.copy(), reference


@pytest.mark.parametrize('name, overrides', [
    ('flmpc', {'constraint_mode': 'exact', 'mn_along_horizon': True}),
    ('flmpc', {'constraint_mode': 'paper', 'mn_along_horizon': False}),
    ('flmpc', {'rate_constraint': 'soft', 'rate_slack_weight': 100.0}),
    ('lmpc', {}), ('ampc', {})])
def test_step_kernels_are_their_parts_in_sequence(name, overrides):
    """The two kernels of a step equal the kernels they call, run one by one (interpreted)."""
    c, state, reference = _controller_mid_run(name, overrides)
    x, ref = c._prepare(state, reference)
    current, desired = c._linearize(x, ref)
    copies = {key: np.copy(getattr(c, key)) for key in ('a_dense', 'lower', 'upper', 'q_vector')}
    free, error, q = np.empty_like(c._free), np.empty_like(c._free), copies['q_vector']
    run = {kernel: interpreted(kernel) for kernel in KERNELS}
    run[free_response_kernel](current, c.prev_state, c.p_free, c.i_bar, c.drift, desired,
                              c.weighted_h, free, error, q[:c.n_dv])
    prev_input = c.prev_input.copy()
    if name == 'flmpc':
        states = np.empty_like(c._horizon_states)
        n, m, m_inv = (np.empty_like(array) for array in c._horizon_maps)
        if c.along_horizon:
            run[horizon_maps_kernel](current, free, c._h_shifted, c.plan, states,
                                     c.fl.theta_guard, c.fl.gains, c.fl.coupling, n, m, m_inv)
        else:
            states[:] = current
            run[fl_maps_kernel](states, c.fl.theta_guard, c.fl.gains, c.fl.coupling, n, m, m_inv)
        rates, rows = free.reshape(c.np_, 6)[:, 1::2], (c.rows_rate_lo.start, c.rows_rate_hi.start)
        if c.exact:
            run[exact_rows_kernel](m_inv[:c.nc], n[:c.nc], m_inv[1:], prev_input, rates,
                                   c.h_rates, c._bounds, copies['a_dense'], copies['lower'],
                                   copies['upper'], *rows)
        else:
            run[paper_boxes_kernel](m[:c.nc], n[:c.nc], m[1:], prev_input, rates, c._bounds,
                                    copies['lower'], copies['upper'], *rows)
    else:
        run[box_bounds_kernel](prev_input, free.reshape(c.np_, 6)[:, 3:6], c._bounds, c.nc,
                               copies['lower'], copies['upper'], c.rows_rate_lo.start,
                               c.rows_rate_hi.start)
    sane = run[qp_data_sane_kernel](q, copies['lower'], copies['upper'], 1e30, 1e20)
    assert c._write_qp(current, desired, False) == sane
    for key, expected in copies.items():
        np.testing.assert_allclose(getattr(c, key), expected, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(c._free, free, rtol=1e-12, atol=1e-14)
    if name == 'flmpc':
        for ours, expected in zip(c._horizon_maps, (n, m, m_inv)):
            np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-14)
    # after the solve: torque, cost, setpoint and the active count, one by one
    c.qp.update(q=c.q_vector, lower=c.lower, upper=c.upper, p_dense=c._hessian_update(),
                a_dense=c.a_dense if c.a_changes else None)
    result = c.qp.solve()
    plan = result.x[:c.n_dv]
    maps = tuple(array[0] for array in c._input_maps[:3]) + (c._input_maps[3],)
    torque, next_input, response = np.empty(3), np.empty(3), np.empty_like(c._response)
    finite = run[torque_command_kernel](prev_input, plan, *maps, c.torque_min, c.torque_max,
                                        torque, next_input)
    cost = run[plan_cost_kernel](c.h, plan, c._free_error, c.q_bar, c.r_bar, response)
    attitude, rates_next = np.empty(3), np.empty(3)
    run[setpoint_kernel](c._free, response, x, *c._setpoint_form, c.rate_min, c.rate_max,
                         attitude, rates_next)
    active = int(np.sum(np.abs(result.y[:c._counted_rows]) > c.qp.dual_zero))
    outputs = [np.empty(3), np.empty(3), np.empty_like(c._response), np.empty(3), np.empty(3)]
    ours = step_outputs_kernel(c.prev_input, plan, c._input_maps, c._torque_limits,
                               tuple(outputs), c._cost_terms,
                               (x, *c._setpoint_form, c.rate_min, c.rate_max), result.y,
                               c._counted_rows, c.qp.dual_zero)
    assert ours[0] == finite and ours[2] == active
    assert ours[1] == pytest.approx(cost, rel=1e-12)
    for array, expected in zip(outputs, (torque, next_input, response, attitude, rates_next)):
        np.testing.assert_allclose(array, expected, rtol=1e-12, atol=1e-14)


CLOSED_LOOP = """
import json, sys
import numpy as np
from flmpc_ros.core.compiled import COMPILED
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
from dataclasses import replace
settings, quad = load_controller_settings(), load_quadrotor_params()
scenario = replace(load_scenario(builtin_scenario_path('case2')), duration_s=1.0)
out = {'compiled': COMPILED}
for kind, overrides in (('flmpc', {}), ('flmpc', {'constraint_mode': 'paper'}),
                        ('ampc', {}), ('lmpc', {})):
    controller = make_controller(kind, settings.updated(overrides), quad)
    trace = run_closed_loop(scenario, controller, quad, settings['ts'])
    out[kind + str(overrides)] = trace.state.tolist()
json.dump(out, sys.stdout)
"""


@pytest.mark.slow
def test_closed_loops_equal_with_and_without_numba():
    """FLMPC_NO_JIT=1 runs the same source interpreted: the trajectories agree to 1e-12."""
    runs = {}
    for no_jit in ('0', '1'):
        env = dict(os.environ, FLMPC_NO_JIT=no_jit, PYTHONPATH=str(REPO))
        done = subprocess.run([sys.executable, '-c', CLOSED_LOOP], env=env, check=True,
                              capture_output=True, text=True, timeout=300)
        runs[no_jit] = json.loads(done.stdout)
    assert runs['1']['compiled'] is False
    assert runs['0']['compiled'] is (not os.environ.get('FLMPC_NO_JIT'))
    for key in runs['0']:
        if key != 'compiled':
            np.testing.assert_allclose(runs['0'][key], runs['1'][key], rtol=0, atol=1e-12,
                                       err_msg=key)
