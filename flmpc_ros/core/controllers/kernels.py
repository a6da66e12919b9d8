"""
The compiled per-step loops of the MPC controllers (see ``flmpc_ros.core.compiled``).

Each kernel writes into arrays its controller preallocated, so that a step
allocates almost nothing; each is tested against its own source run interpreted
and against an independent numpy formula, and the two a step calls
(``flmpc_qp_kernel``/``box_qp_kernel`` and ``step_outputs_kernel``) against the
kernels they are made of, run one by one (``test/unit/test_compiled.py``).
"""

import math

from flmpc_ros.core.compiled import compiled_as, kernel
from flmpc_ros.core.feedback import fl_maps_kernel
from flmpc_ros.core.model import body_rates_from_trig
from flmpc_ros.core.prediction import write_input_response
import numpy as np


@kernel
def free_response_kernel(current, previous, p_free, i_bar, drift, desired, weighted_h, free,
                         free_error, q):
    """
    Write the free response, its error and the QP's linear term, in place.

    free = P_free (z - z_prev) + I_bar z + drift (the prediction with dV = 0, eq. 22),
    free_error = free - Z_d (Z_d: the desired state at every step), q = H' Q_bar free_error.
    The loops run down columns (the matrices are stored column-major): independent
    sums over contiguous memory, each still added up in the order of its terms.
    """
    n = current.size
    for row in range(free.size):
        free[row] = drift[row]
    for col in range(n):
        change, level = current[col] - previous[col], current[col]
        for row in range(free.size):
            free[row] += p_free[row, col] * change + i_bar[row, col] * level
    for row in range(free.size):
        free_error[row] = free[row] - desired[row % n]
    q[:] = 0.0
    for col in range(free.size):
        error = free_error[col]
        for row in range(q.size):
            q[row] += weighted_h[row, col] * error


@kernel
def setpoint_kernel(free, response, measured, euler_state, theta_guard, rate_min, rate_max,
                    attitude, rates):
    """
    Write the setpoint of the next step: the attitude and body rates predicted at k+1.

    The predicted state free[:6] + response[:6] is z (FLMPC, ``euler_state``: the rates
    are W^-1 Omega_dot with theta clipped to the guard) or x (LMPC, AMPC). A
    non-finite attitude becomes the measured one, non-finite rates zero; the rates
    are clamped to their bounds.
    """
    s = np.empty(6)
    for k in range(6):
        s[k] = free[k] + response[k]
    if euler_state:
        phi, theta_raw, psi = s[0], s[2], s[4]
        theta = min(max(theta_raw, -theta_guard), theta_guard)
        p, q, r = body_rates_from_trig(math.sin(phi), math.cos(phi), math.sin(theta),
                                       math.cos(theta), s[1], s[3], s[5])
    else:
        phi, theta_raw, psi, p, q, r = s[0], s[1], s[2], s[3], s[4], s[5]
    if math.isfinite(phi) and math.isfinite(theta_raw) and math.isfinite(psi):
        attitude[0], attitude[1], attitude[2] = phi, theta_raw, psi
    else:
        attitude[0], attitude[1], attitude[2] = measured[0], measured[1], measured[2]
    if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
        p, q, r = 0.0, 0.0, 0.0
    rates[0] = min(max(p, rate_min[0]), rate_max[0])
    rates[1] = min(max(q, rate_min[1]), rate_max[1])
    rates[2] = min(max(r, rate_min[2]), rate_max[2])


@kernel
def torque_command_kernel(prev_input, plan, n, m, m_inv, inertia, torque_min, torque_max,
                          torque, next_input):
    """
    Write U = I M^-1 (v[k-1] + dv[k] - N), clamped, and v[k] = N + M U / I of that U.

    (For LMPC and AMPC, N = 0, M = I and the inertia ones: v is the torque.) A
    non-finite U becomes the zero torque, clamped; the return value says if U was finite.
    """
    finite = True
    for row in range(3):
        value = 0.0
        for col in range(3):
            value += m_inv[row, col] * (prev_input[col] + plan[col] - n[col])
        torque[row] = inertia[row] * value
        finite = finite and math.isfinite(torque[row])
    for row in range(3):
        value = torque[row] if finite else 0.0
        torque[row] = min(max(value, torque_min[row]), torque_max[row])
    for row in range(3):
        value = n[row]
        for col in range(3):
            value += m[row, col] * torque[col] / inertia[col]
        next_input[row] = value
    return finite


@kernel
def qp_data_sane_kernel(q, lower, upper, infinity, max_q):
    """Return whether q is finite and below max_q, every bound ordered and inside +-infinity."""
    for value in q:
        if not abs(value) < max_q:  # NaN fails this too
            return False
    for row in range(lower.size):
        if not -infinity <= lower[row] <= upper[row] <= infinity:
            return False
    return True


@kernel
def plan_cost_kernel(h, plan, free_error, q_bar, r_bar, response):
    """
    Write H dV into response; return J = e' Q_bar e + dV' R_bar dV, e = free - Z_d + H dV.

    The MPC objective at the plan, as StepInfo reports it.
    """
    cost = 0.0
    for row in range(h.shape[0]):
        value = 0.0
        for col in range(plan.size):
            value += h[row, col] * plan[col]
        response[row] = value
        error = free_error[row] + value
        cost += q_bar[row] * error * error
    for col in range(plan.size):
        cost += r_bar[col] * plan[col] * plan[col]
    return cost


@kernel
def horizon_maps_kernel(z, free, h_shifted, plan, states, theta_guard, gains, coupling, n, m,
                        m_inv):
    """
    Write N, M, M^-1 along the horizon: at z[k] and at the states the last plan predicts.

    states = (z[k], free + H (plan shifted by one step)); then ``fl_maps_kernel``.
    (h_shifted column-major, the sums run down its columns as in ``free_response_kernel``.)
    """
    flat = states.reshape(states.size)  # row k + 1 holds free[6 k: 6 k + 6] + ...
    for k in range(6):
        flat[k] = z[k]
    for row in range(free.size):
        flat[6 + row] = free[row]
    for col in range(plan.size):
        move = plan[col]
        for row in range(free.size):
            flat[6 + row] += h_shifted[row, col] * move
    fl_maps_kernel(states, theta_guard, gains, coupling, n, m, m_inv)


@kernel
def paper_boxes_kernel(m_in, n_in, m_rate, prev_input, euler_rates, bounds, lower, upper,
                       rate_lo_row, rate_hi_row):
    """
    Write the paper's boxes (eq. 30-31) on the moves: v_lim = N + M u_lim, Omega_lim = M omega_lim.

    The bounds of the input rows of step j are v_lim[k+j] - v[k-1], those of the
    rate rows of step i Omega_lim[k+i] - the free Euler-angle rates; min/max of the
    two mapped limits keeps each box non-empty where M has negative entries.
    """
    for j in range(n_in.shape[0]):
        for row in range(3):
            v_a, v_b = n_in[j, row], n_in[j, row]
            for col in range(3):
                v_a += m_in[j, row, col] * bounds[0, col]
                v_b += m_in[j, row, col] * bounds[1, col]
            lower[3 * j + row] = min(v_a, v_b) - prev_input[row]
            upper[3 * j + row] = max(v_a, v_b) - prev_input[row]
    for i in range(m_rate.shape[0]):
        for row in range(3):
            r_a, r_b = 0.0, 0.0
            for col in range(3):
                r_a += m_rate[i, row, col] * bounds[2, col]
                r_b += m_rate[i, row, col] * bounds[3, col]
            lower[rate_lo_row + 3 * i + row] = min(r_a, r_b) - euler_rates[i, row]
            upper[rate_hi_row + 3 * i + row] = max(r_a, r_b) - euler_rates[i, row]


@kernel
def exact_rows_kernel(m_inv_in, n_in, m_inv_rate, prev_input, euler_rates, h_rates, bounds,
                      a, lower, upper, rate_lo_row, rate_hi_row):
    """
    Write FLMPC's exact constraint rows and bounds into A, lower and upper, in place.

    Input rows of step j: block (j, l) of A is M^-1[k+j] for l <= j (v[k+j] is
    v[k-1] plus the moves up to j), bounds u_lim - M^-1[k+j] (v[k-1] - N[k+j]).
    Rate rows of step i: M^-1[k+i] H_rates[i], bounds omega_lim - M^-1[k+i] times
    the free Euler-angle rates. ``bounds`` = (u_min, u_max, omega_min, omega_max), (4, 3).
    """
    nc = n_in.shape[0]
    for j in range(nc):
        for row in range(3):
            r = 3 * j + row
            offset = 0.0
            for col in range(3):
                offset += m_inv_in[j, row, col] * (prev_input[col] - n_in[j, col])
            for block in range(j + 1):
                for col in range(3):
                    a[r, 3 * block + col] = m_inv_in[j, row, col]
            lower[r] = bounds[0, row] - offset
            upper[r] = bounds[1, row] - offset
    for i in range(h_rates.shape[0]):
        h_0, h_1, h_2 = h_rates[i, 0], h_rates[i, 1], h_rates[i, 2]
        for row in range(3):
            lo, hi = rate_lo_row + 3 * i + row, rate_hi_row + 3 * i + row
            w_0, w_1, w_2 = m_inv_rate[i, row, 0], m_inv_rate[i, row, 1], m_inv_rate[i, row, 2]
            for var in range(h_rates.shape[2]):  # one pass along contiguous rows
                value = w_0 * h_0[var] + w_1 * h_1[var] + w_2 * h_2[var]
                a[lo, var] = value
                a[hi, var] = value  # the same row unless soft
            offset = w_0 * euler_rates[i, 0] + w_1 * euler_rates[i, 1] + w_2 * euler_rates[i, 2]
            lower[lo] = bounds[2, row] - offset
            upper[hi] = bounds[3, row] - offset


def _product_loops(a, b, out):
    for row in range(a.shape[0]):
        for col in range(b.shape[1]):
            value = 0.0
            for k in range(a.shape[1]):
                value += a[row, k] * b[k, col]
            out[row, col] = value


@compiled_as(_product_loops)
def product_into(a, b, out):
    """Write the matrix product a b into out (small matrices: loops inside kernels)."""
    np.matmul(a, b, out=out)


@kernel
def condense_kernel(phi, q_bar, r_bar, h, drift_response, weighted_h, hessian, a,
                    rate_lo_row, rate_hi_row):
    """
    Write AMPC's prediction from phi = expm([[A, B, f0], [0, 0, 0]] Ts), in place.

    With S_l = sum_{t<=l} Ad^t: block (i, j) of H is S_{i-j} Bd (j <= i), the drift
    response of step i is S_i d; then H' Q_bar, the Hessian H' Q_bar H + R_bar, and
    the rate rows of A (the body-rate rows 3:6 of each block row of H).
    """
    n, m = 6, 3
    horizon = drift_response.size // n
    # contiguous copies: Ad, and the inputs' columns Bd and the drift d side by side
    ad, inputs = phi[:n, :n].copy(), phi[:n, n:n + m + 1].copy()
    power, partial, product = np.eye(n), np.zeros((n, n)), np.empty((n, n))
    responses, step_responses = np.empty((n, m + 1)), np.empty((horizon, n, m))
    for lag in range(horizon):
        partial += power
        product_into(partial, inputs, responses)
        step_responses[lag] = responses[:, :m]
        drift_response[lag * n:(lag + 1) * n] = responses[:, m]
        product_into(power, ad, product)
        power, product = product, power
    write_input_response(step_responses, h)
    n_dv = h.shape[1]
    weighted_h[:, :] = h.T * q_bar
    hessian[:n_dv, :n_dv] = weighted_h @ h
    for k in range(n_dv):
        hessian[k, k] += r_bar[k]
    for i in range(horizon):  # whole blocks: few copies, each cheap in either mode
        rates = h[i * n + 3:i * n + 6, :]
        a[rate_lo_row + 3 * i:rate_lo_row + 3 * i + 3, :n_dv] = rates
        a[rate_hi_row + 3 * i:rate_hi_row + 3 * i + 3, :n_dv] = rates


@kernel
def box_bounds_kernel(prev_input, free_rates, bounds, nc, lower, upper, rate_lo_row,
                      rate_hi_row):
    """
    Write LMPC's and AMPC's bounds: U_lim - U[k-1] on the input rows of each step j.

    (U[k+j] = U[k-1] plus the moves up to j) and omega_lim - the free body rates on
    the rate rows. ``bounds`` = (U_min, U_max, omega_min, omega_max), (4, 3).
    """
    for j in range(nc):
        for axis in range(3):
            lower[3 * j + axis] = bounds[0, axis] - prev_input[axis]
            upper[3 * j + axis] = bounds[1, axis] - prev_input[axis]
    for i in range(free_rates.shape[0]):
        for axis in range(3):
            lower[rate_lo_row + 3 * i + axis] = bounds[2, axis] - free_rates[i, axis]
            upper[rate_hi_row + 3 * i + axis] = bounds[3, axis] - free_rates[i, axis]


# ----- one kernel before the solve and one after it ------------------------------------------
# A step of the MPC controllers is these two calls around the solver: each dispatch from
# Python costs more than most of the arithmetic it starts (docs/performance.md).

@kernel
def flmpc_qp_kernel(z, prev_state, desired, prediction, response, horizon, fl, maps,
                    first_step, prev_input, constraints, qp):
    """
    Write FLMPC's QP of this step in place; return whether its data are sane.

    The free response and the gradient (``free_response_kernel``), N, M, M^-1 held
    at z[k] or along the horizon (``horizon_maps_kernel``), v[k-1] on the first step
    (v = N + M U / I at zero torque: N), then the exact rows or the paper's boxes,
    and the check of q and the bounds (``qp_data_sane_kernel``).
    """
    p_free, i_bar, drift, weighted_h = prediction
    free, free_error, q = response
    along_horizon, h_shifted, plan, states = horizon
    theta_guard, gains, coupling = fl
    n, m, m_inv = maps
    exact, h_rates, bounds, rate_lo_row, rate_hi_row = constraints
    a, lower, upper, infinity, max_q = qp
    nc = plan.size // 3
    free_response_kernel(z, prev_state, p_free, i_bar, drift, desired, weighted_h, free,
                         free_error, q[:plan.size])
    if along_horizon:
        horizon_maps_kernel(z, free, h_shifted, plan, states, theta_guard, gains, coupling, n,
                            m, m_inv)
    else:  # held at z[k]: the same maps at every step of the horizon
        for k in range(states.shape[0]):
            states[k, :] = z
        fl_maps_kernel(states, theta_guard, gains, coupling, n, m, m_inv)
    if first_step:  # as if zero torque had been applied
        prev_input[:] = n[0]
    euler_rates = free.reshape(h_rates.shape[0], 6)[:, 1::2]
    if exact:
        exact_rows_kernel(m_inv[:nc], n[:nc], m_inv[1:], prev_input, euler_rates, h_rates,
                          bounds, a, lower, upper, rate_lo_row, rate_hi_row)
    else:
        paper_boxes_kernel(m[:nc], n[:nc], m[1:], prev_input, euler_rates, bounds, lower,
                           upper, rate_lo_row, rate_hi_row)
    return qp_data_sane_kernel(q, lower, upper, infinity, max_q)


@kernel
def box_qp_kernel(x, prev_state, desired, prediction, response, first_step, prev_input,
                  constraints, qp):
    """
    Write LMPC's and AMPC's QP of this step in place; return whether its data are sane.

    The free response and the gradient, U[k-1] = 0 on the first step, the box bounds
    (``box_bounds_kernel``) and the data check; ``constraints`` = (bounds, nc,
    rate_lo_row, rate_hi_row), ``qp`` = (lower, upper, infinity, max_q) and q in ``response``.
    """
    p_free, i_bar, drift, weighted_h = prediction
    free, free_error, q = response
    bounds, nc, rate_lo_row, rate_hi_row = constraints
    lower, upper, infinity, max_q = qp
    free_response_kernel(x, prev_state, p_free, i_bar, drift, desired, weighted_h, free,
                         free_error, q[:3 * nc])
    if first_step:
        prev_input[:] = 0.0
    box_bounds_kernel(prev_input, free.reshape(-1, 6)[:, 3:6], bounds, nc, lower, upper,
                      rate_lo_row, rate_hi_row)
    return qp_data_sane_kernel(q, lower, upper, infinity, max_q)


@kernel
def step_outputs_kernel(prev_input, plan, input_maps, torque_limits, outputs, cost_terms,
                        setpoint_form, duals, counted_rows, dual_zero):
    """
    Write the torque, v[k], H dV and the next setpoint of this plan; return (finite, J, active).

    ``torque_command_kernel`` with the maps at k (``input_maps`` = (N, M, M^-1, inertia),
    the maps' first rows), then ``plan_cost_kernel`` and ``setpoint_kernel``;
    ``outputs`` = (torque, next_input, response, attitude, rates). ``active`` counts
    the first ``counted_rows`` rows whose dual exceeds ``dual_zero`` in magnitude (the
    rows at a bound: DAQP's active set, dual_zero = 0; OSQP leaves round-off of ~1e-17
    in an inactive row's dual, so there it is the solver's tolerance).
    """
    n, m, m_inv, inertia = input_maps
    torque_min, torque_max = torque_limits
    torque, next_input, response, attitude, rates = outputs
    h, free, free_error, q_bar, r_bar = cost_terms
    measured, euler_state, theta_guard, rate_min, rate_max = setpoint_form
    finite = torque_command_kernel(prev_input, plan, n[0], m[0], m_inv[0], inertia, torque_min,
                                   torque_max, torque, next_input)
    cost = plan_cost_kernel(h, plan, free_error, q_bar, r_bar, response)
    setpoint_kernel(free, response, measured, euler_state, theta_guard, rate_min, rate_max,
                    attitude, rates)
    active = 0
    for row in range(counted_rows):
        if abs(duals[row]) > dual_zero:
            active += 1
    return finite, cost, active
