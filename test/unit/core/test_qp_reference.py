"""
FLMPC's QP rebuilt from first principles, solved by Clarabel, against ``controller.plan``.

The reference is written here, not read from the controller's matrices:

- the target system z_i'' = -z_i - k_i z_i' + v_i per axis (feedback.py), discretized
  with scipy.signal.cont2discrete (ZOH);
- the prediction is an explicit rollout of the velocity form, dz[k+1] = Ad dz[k] + Bd dv[k],
  z[k+1] = z[k] + dz[k+1], from dz[k] = z[k] - z[k-1], with dv[k+j] = d_j for j < Nc and
  0 after;
- J(d) = sum_i (z[k+i] - z_d)' Q_i (z[k+i] - z_d) + sum_j d_j' R d_j (Q_Np = S);
- the limits are on the torque and the body rates themselves: the torque at k+j is the
  one that produces v[k+j] = v[k-1] + d_0 + ... + d_j through the plant's own Euler
  accelerations, v = Omega'' + Omega + k Omega' with Omega'' = W_dot omega + W omega_dot and
  omega_dot = I^-1 (U - omega x I omega); W_dot omega by the complex step (exact to
  rounding); the body rates at k+i are W^-1 Omega'(k+i);
- W, W_dot and the gyroscopic terms are evaluated at z[k] (held M/N) or, along the horizon
  (the default), at z[k] for j = 0 and at the states the previous plan, shifted by one step,
  predicts for k+j (the paper's M[k+i-1], N[k+i-1]).

z[k-1], v[k-1] and the previous plan are the controller's memory before the step (on the
first step, z[k-1] is one period of zero torque back: z[k] = Ad z[k-1] + Bd v(U = 0)).
Every map is affine in d: it is built column by column from the rollout.
"""

import clarabel
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest
from scipy import signal, sparse

QUAD = load_quadrotor_params()
INERTIA = np.array([QUAD.ixx, QUAD.iyy, QUAD.izz])
CASE2 = np.array([0.2, 0.8, 1.3])
CHECKED_STEPS = (0, 1, 2, 5, 10, 20, 40, 80)
# DAQP (the default) solves the QP exactly (active set); OSQP to its eps of 1e-12, which
# leaves ~1e-8 in a plan of moves up to ~5
PLAN_TOLERANCE = {'daqp': 1e-8, 'osqp': 1e-7}


def w_matrix(phi, theta):
    """Return W with Omega' = W omega (Z-Y-X Euler rates from body rates); complex-safe."""
    s, c, t, sec = np.sin(phi), np.cos(phi), np.tan(theta), 1.0 / np.cos(theta)
    return np.array([[1.0, s * t, c * t], [0.0, c, -s], [0.0, s * sec, c * sec]])


def virtual_input(z, torque, gains):
    """Return v = Omega'' + Omega + k Omega' that the torque gives at the FL state z."""
    phi, theta = z[0], z[2]
    euler_rates = np.array(z[1::2])
    omega = np.linalg.solve(w_matrix(phi, theta), euler_rates)
    omega_dot = (torque - np.cross(omega, INERTIA * omega)) / INERTIA
    step = 1e-30  # complex step: d/dt W(phi(t), theta(t)) at (phi', theta') = z[1], z[3]
    w_dot = np.imag(w_matrix(phi + 1j * step * z[1], theta + 1j * step * z[3])) / step
    euler_accelerations = w_dot @ omega + w_matrix(phi, theta) @ omega_dot
    return euler_accelerations + np.array(z[0::2]) + np.asarray(gains) * euler_rates


def torque_for(z, v, gains):
    """Invert virtual_input (affine in the torque) at z."""
    base = virtual_input(z, np.zeros(3), gains)
    jacobian = np.column_stack([virtual_input(z, e, gains) - base for e in np.eye(3)])
    return np.linalg.solve(jacobian, v - base)


def rollout(ad, bd, z, z_prev, moves, np_):
    """Return z[k+1..k+Np] (Np, 6) of the velocity form under the moves (Nc, 3)."""
    dz, level, out = z - z_prev, z.copy(), []
    for i in range(np_):
        dz = ad @ dz + bd @ (moves[i] if i < len(moves) else np.zeros(3))
        level = level + dz
        out.append(level)
    return np.array(out)


def affine(function, n_var):
    """Return (value at 0, Jacobian) of an affine function of R^n_var, column by column."""
    base = np.asarray(function(np.zeros(n_var)), dtype=float).reshape(-1)
    columns = [np.asarray(function(e), dtype=float).reshape(-1) - base for e in np.eye(n_var)]
    return base, np.column_stack(columns)


def reference_plan(settings, z, z_prev, v_prev, previous_plan, along_horizon):
    """Solve min J(d) s.t. the torque and rate limits with Clarabel; return d (3 Nc)."""
    np_, nc, ts = settings['prediction_horizon'], settings['control_horizon'], settings['ts']
    gains = np.asarray(settings['fl_gains'], dtype=float)
    a = np.zeros((6, 6))
    b = np.zeros((6, 3))
    for axis, k in enumerate(gains):
        a[2 * axis:2 * axis + 2, 2 * axis:2 * axis + 2] = [[0.0, 1.0], [-1.0, -k]]
        b[2 * axis + 1, axis] = 1.0
    ad, bd, *_ = signal.cont2discrete((a, b, np.eye(6), np.zeros((6, 3))), ts, method='zoh')
    n_var = 3 * nc
    if z_prev is None:  # the first step: as if one period of zero torque had led to z[k]
        v_prev = virtual_input(z, np.zeros(3), gains)
        z_prev = np.linalg.solve(ad, z - bd @ v_prev)

    def predicted(d):
        return rollout(ad, bd, z, z_prev, d.reshape(nc, 3), np_)

    # where W, N are evaluated: z[k], then the previous plan shifted by one step
    if along_horizon:
        shifted = np.concatenate((previous_plan[3:], np.zeros(3))).reshape(nc, 3)
        map_states = np.vstack((z, rollout(ad, bd, z, z_prev, shifted, np_)))
    else:
        map_states = np.tile(z, (np_ + 1, 1))
    weights = [np.diag(settings['flmpc.q'])] * (np_ - 1) + [np.diag(settings['flmpc.s'])]
    desired = np.array([CASE2[0], 0.0, CASE2[1], 0.0, CASE2[2], 0.0])
    r = np.diag(np.tile(settings['flmpc.r'], nc))

    def cost_residual(d):  # J = |residual|^2
        errors = predicted(d) - desired
        stage = [np.sqrt(np.diag(q)) * e for q, e in zip(weights, errors)]
        return np.concatenate(stage + [np.sqrt(np.diag(r)) * d])

    def torques(d):  # U[k+j], j < Nc
        v = v_prev + np.cumsum(d.reshape(nc, 3), axis=0)
        return np.concatenate([torque_for(map_states[j], v[j], gains) for j in range(nc)])

    def body_rates(d):  # omega[k+i] = W^-1 Omega'[k+i], i = 1..Np
        z_pred = predicted(d)
        return np.concatenate([
            np.linalg.solve(w_matrix(map_states[i][0], map_states[i][2]), z_pred[i - 1][1::2])
            for i in range(1, np_ + 1)])

    res0, res_jac = affine(cost_residual, n_var)
    hessian = 2.0 * res_jac.T @ res_jac
    gradient = 2.0 * res_jac.T @ res0
    rows, bounds = [], []
    for function, low, high, count in (
            (torques, settings['torque_min'], settings['torque_max'], nc),
            (body_rates, settings['rate_min'], settings['rate_max'], np_)):
        base, jac = affine(function, n_var)
        rows += [jac, -jac]
        bounds += [np.tile(high, count) - base, base - np.tile(low, count)]
    a_stack = np.vstack(rows)
    b_stack = np.concatenate(bounds)
    options = clarabel.DefaultSettings()
    options.verbose = False
    options.tol_gap_abs = options.tol_gap_rel = options.tol_feas = 1e-12
    options.tol_ktratio = 1e-10
    solver = clarabel.DefaultSolver(sparse.csc_matrix(np.triu(hessian)), gradient,
                                    sparse.csc_matrix(a_stack), b_stack,
                                    [clarabel.NonnegativeConeT(len(b_stack))], options)
    solution = solver.solve()
    assert str(solution.status) == 'Solved'
    x = np.array(solution.x)
    active = np.abs(a_stack @ x - b_stack) < 1e-7
    return polish(hessian, gradient, a_stack, b_stack, x, active), int(active.sum())


def polish(hessian, gradient, a_rows, b_rows, x, active):
    """Solve the KKT system of Clarabel's active set exactly (an interior point stops short)."""
    if not active.any():
        return np.linalg.solve(hessian, -gradient)
    a_act = a_rows[active]
    n, m = hessian.shape[0], a_act.shape[0]
    kkt = np.block([[hessian, a_act.T], [a_act, np.zeros((m, m))]])
    solution = np.linalg.lstsq(kkt, np.concatenate((-gradient, b_rows[active])), rcond=None)[0]
    polished = solution[:n]
    # the polished point must be Clarabel's (the active set was right)
    np.testing.assert_allclose(polished, x, atol=1e-5)
    return polished


@pytest.mark.parametrize('along_horizon', [True, False], ids=['along_horizon', 'held'])
@pytest.mark.parametrize('solver', ['daqp', 'osqp'])
def test_plan_equals_the_rebuilt_qp(along_horizon, solver):
    overrides = {'controller_type': 'flmpc', 'mn_along_horizon': along_horizon,
                 'solver': solver, 'osqp.eps_abs': 1e-12, 'osqp.eps_rel': 1e-12,
                 'osqp.max_iter': 200000}
    settings = load_controller_settings(overrides=overrides)
    assert settings['constraint_mode'] == 'exact' and settings['rate_constraint'] == 'hard'
    controller = make_controller('flmpc', settings, QUAD)
    plant = QuadrotorPlant(QUAD)
    total_active = 0
    for k in range(max(CHECKED_STEPS) + 1):
        x = plant.state
        memory = (controller.prev_state, controller.prev_input, controller.plan.copy())
        torque, info = controller.step(x, CASE2)
        if k in CHECKED_STEPS:
            assert not info.fallback_used
            z = controller.fl.to_z(x)
            expected, active = reference_plan(settings, z, *memory, along_horizon)
            total_active += active
            np.testing.assert_allclose(controller.plan, expected, rtol=0.0,
                                       atol=PLAN_TOLERANCE[solver], err_msg=f'step {k}')
        plant.step(torque, settings['ts'])
    assert total_active > 0  # the limits did shape some of the plans
