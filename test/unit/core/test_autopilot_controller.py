"""
flmpc_rate, the FLMPC on the plant an autopilot presents (issue 14).

References: scipy's solve_ivp of the lag plant (Phi_dot = W(Phi) omega, omega_dot =
(omega_cmd(t - d) - omega) / tau) with piecewise-constant delayed commands, scipy's
linprog for the support of the rate polytope against brute-force sampling of the
body-rate box, and the in-process matrix of issue 14 (flmpc_ros.bench.autopilot).
"""

import math

from flmpc_ros.bench.autopilot import (
    acceptance_failures, autopilot_settings, Cell, cells, fly_cell, format_robustness,
    format_row, identified_model, identified_settings, measure, ROBUST_FILE, robust_overrides,
    run_cell, scenario_setpoint)
from flmpc_ros.core.config import config_dir, load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.controllers.autopilot import (
    lag_discretization, lag_model, predict_through_lag, rate_change_bounds, rate_polytope)
from flmpc_ros.core.model import attitude_dynamics, euler_rate_matrix
from flmpc_ros.core.rate_loop import margin_for_peak_gain
from flmpc_ros.sim.autopilot import AutopilotVehicle, DelayLine, run_autopilot_loop
from flmpc_ros.sim.metrics import CONVERGED_BAND_RAD, MAX_CROSSINGS, wrap_angle
import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp
from scipy.optimize import linprog

QUAD = load_quadrotor_params()
# the model as configured: these tests check the prediction and the constraints of one
# fixed model (identification, which replaces it once confident, has tests of its own)
SETTINGS = load_controller_settings().replace(rate_loop_identify=False)
TS = SETTINGS['ts']
PAPER_HORIZONS = {'flmpc_rate.prediction_horizon': 10, 'flmpc_rate.control_horizon': 10}


def lag_plant(commands, tau_s):
    """Return the right-hand side of the lag plant; commands(t) the rate command at t."""
    def derivative(t, s):
        euler = attitude_dynamics(s, np.zeros(3), QUAD.inertia, np.sin, np.cos)[:3]
        return np.concatenate((euler, (commands(t) - s[3:6]) / tau_s))
    return derivative


def integrate_pieces(x0, pieces, tau_s):
    """Integrate the lag plant over (duration, command) pieces; tau 0: omega = command."""
    x, states = np.array(x0, dtype=float), []
    for duration, command in pieces:
        if duration <= 0.0:
            continue
        command = np.asarray(command, dtype=float)
        if tau_s == 0.0:
            x[3:6] = command
            x = solve_ivp(lambda _, s: np.concatenate((attitude_dynamics(
                s, np.zeros(3), QUAD.inertia, np.sin, np.cos)[:3], np.zeros(3))),
                (0.0, duration), x, method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]
        else:
            x = solve_ivp(lag_plant(lambda _, c=command: c, tau_s), (0.0, duration), x,
                          method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]
        states.append(x.copy())
    return x, states


# ----- the model ----------------------------------------------------------------------------

@pytest.mark.parametrize('tau_s', [0.005, 0.03, 0.1])
def test_lag_discretization_solves_one_axis(tau_s):
    """Ad, Bd of one axis equal solve_ivp of phi'' = (w - phi') / tau over Ts."""
    ad, bd = lag_model(tau_s, TS)
    z0, w = np.array([0.3, -0.7, 0.0, 0.0, 0.0, 0.0]), np.array([1.1, 0.0, 0.0])
    exact = solve_ivp(lambda _, s: [s[1], (w[0] - s[1]) / tau_s], (0.0, TS), z0[:2],
                      method='DOP853', rtol=1e-13, atol=1e-14).y[:, -1]
    np.testing.assert_allclose((ad @ z0 + bd @ w)[:2], exact, atol=1e-12)


def test_ideal_loop_is_the_limit_of_the_lag():
    """The ideal loop is the lag's limit: continuous (phi += Ts w), no division by 0."""
    ad0, bd0 = lag_model(0.0, TS)
    ad, bd = lag_model(1e-7, TS)
    np.testing.assert_allclose(ad, ad0, atol=1e-6)
    np.testing.assert_allclose(bd, bd0, atol=1e-6)
    assert lag_discretization(0.0, TS) == (0.0, 0.0, TS)


@pytest.mark.parametrize('tau_s', [0.0, 0.01, 0.03, 0.06])
def test_predict_through_lag_matches_solve_ivp(tau_s):
    """Piecewise-constant commands, the first one not from the start: solve_ivp to 1e-6."""
    x0 = np.array([0.2, -0.5, 2.9, 0.4, -1.1, 0.9])
    schedule = [(0.004, [1.2, 0.3, -0.4]), (0.014, [-0.5, 1.4, 0.2]), (0.031, [0.0, -1.0, 1.5])]
    horizon = 0.047
    pieces = [(0.004, x0[3:6])]  # before the first command: the rates it had
    bounds = [offset for offset, _ in schedule] + [horizon]
    pieces += [(bounds[i + 1] - bounds[i], cmd) for i, (_, cmd) in enumerate(schedule)]
    exact, _ = integrate_pieces(x0, pieces, tau_s)
    np.testing.assert_allclose(predict_through_lag(x0, schedule, horizon, tau_s), exact,
                               atol=1e-6)


def test_delay_compensation_uses_the_commands_sent_since_the_stamp():
    """
    The plan starts at the state the autopilot will have when this command acts.

    Five steps send commands; the sixth state is 23 ms old and the link delays 40 ms:
    the compensated state equals solve_ivp from the stamp through each command from its
    send time + delay, to now + delay.
    """
    tau_s, delay = 0.03, 0.04
    controller = make_controller('flmpc_rate', SETTINGS.replace(rate_loop_tau_s=[tau_s] * 3), QUAD)
    x = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0])
    sent = []
    for k in range(5):
        controller.set_timing(0.0, delay, now_s=k * TS)
        _, info = controller.step(x, [-0.25, -0.2, 0.5])
        sent.append((k * TS, info.predicted_rates.copy()))
    now, age = 5 * TS, 0.023
    measured = np.array([0.11, -0.21, 0.31, -0.4, -0.3, 0.5])
    controller.set_timing(age, delay, now_s=now)
    controller.step(measured, [-0.25, -0.2, 0.5])
    stamp, end = now - age, now + delay
    # the reference: each command acts from send + delay; the one in effect at the stamp first
    starts = [(t + delay, cmd) for t, cmd in sent]
    in_effect = [cmd for t, cmd in starts if t <= stamp]
    later = [(t, cmd) for t, cmd in starts if stamp < t < end]
    pieces, clock = [], stamp
    current = in_effect[-1] if in_effect else measured[3:6]
    for t, cmd in later:
        pieces.append((t - clock, current))
        clock, current = t, cmd
    pieces.append((end - clock, current))
    exact, _ = integrate_pieces(measured, pieces, tau_s)
    z = controller.trajectory[0]
    np.testing.assert_allclose(z[0::2], exact[0:3], atol=1e-7)
    np.testing.assert_allclose(controller.linearization[4][0], exact[3:6], atol=1e-7)
    report = controller.timing_report()
    assert report['compensation_s'] == pytest.approx(age + delay)
    assert report['link_delay_s'] == delay and report['state_age_s'] == age


@pytest.mark.parametrize('tau_s', [0.0, 0.03])
def test_prediction_is_exact_where_w_is_constant(tau_s):
    """Roll alone from level (W = I along it): the plan's z equals the lag plant's."""
    controller = make_controller('flmpc_rate', SETTINGS.replace(rate_loop_tau_s=[tau_s] * 3), QUAD)
    x0 = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0])
    controller.set_timing(0.0, 0.0, now_s=0.0)
    controller.step(x0, [0.4, 0.0, 0.0])
    commands = controller.planned_commands
    pieces = [(TS, c) for c in commands] + [(TS, commands[-1])] * (controller.np_ - len(commands))
    _, states = integrate_pieces(x0, pieces, tau_s)
    predicted = controller.trajectory[1:]
    np.testing.assert_allclose(predicted[:, 0], [s[0] for s in states], atol=1e-9)
    np.testing.assert_allclose(predicted[:, 1], [s[3] for s in states], atol=1e-9)


def test_prediction_follows_the_nonlinear_plant_in_a_case2_transient():
    """
    Tilted, all axes moving: the linear prediction stays within 2 mrad of the lag plant.

    W is frozen at the attitudes the previous plan predicted; the planned commands are
    integrated through the true kinematics Phi_dot = W(Phi) omega.
    """
    tau_s = float(SETTINGS['rate_loop_tau_s'][0])
    # the paper's horizon, 10 steps: over the shipped 40 the frozen W drifts further
    settings = SETTINGS.replace(**PAPER_HORIZONS)
    controller = make_controller('flmpc_rate', settings, QUAD)
    vehicle = AutopilotVehicle('first_order', tau_s=tau_s, quad=QUAD, settings=settings)
    for k in range(30):  # into the transient of case 2: the rates near their bounds
        controller.set_timing(0.0, 0.0, now_s=k * TS)
        _, info = controller.step(vehicle.state, [0.2, 0.8, 1.3])
        vehicle.command(rates_frd=info.predicted_rates)
        vehicle.step(TS)
    x0 = vehicle.state
    assert np.max(np.abs(x0[3:6])) > 1.0 and abs(x0[1]) > 0.2
    controller.set_timing(0.0, 0.0, now_s=30 * TS)
    controller.step(x0, [0.2, 0.8, 1.3])
    commands = controller.planned_commands
    pieces = [(TS, c) for c in commands] + [(TS, commands[-1])] * (controller.np_ - len(commands))
    _, states = integrate_pieces(x0, pieces, tau_s)
    angles = np.array([s[0:3] for s in states])
    np.testing.assert_allclose(controller.trajectory[1:, 0::2], angles, atol=2e-3)
    np.testing.assert_allclose(controller.trajectory[1, 0::2], angles[0], atol=1e-4)


# ----- the constraints ----------------------------------------------------------------------

@pytest.mark.parametrize('phi, theta', [(0.0, 0.0), (0.4, -0.6), (-1.2, 1.1), (2.5, 0.3)])
def test_rate_polytope_is_the_body_rate_box_through_w(phi, theta):
    """
    Support of the polytope (linprog on its rows) = max over the box mapped by W.

    The box's image is sampled: its corners (where a linear function peaks) and random
    points; every sample lies in the polytope, and points just outside the box do not.
    """
    rate_min, rate_max = SETTINGS['rate_min'], SETTINGS['rate_max']
    a, lower, upper = rate_polytope(phi, theta, rate_min, rate_max)
    w = euler_rate_matrix(phi, theta)
    rng = np.random.default_rng(7)
    corners = np.array(np.meshgrid(*zip(rate_min, rate_max))).reshape(3, -1).T
    samples = np.vstack((corners, rng.uniform(rate_min, rate_max, (2000, 3))))
    images = samples @ w.T
    for direction in rng.normal(size=(25, 3)):
        res = linprog(-direction, A_ub=np.vstack((a, -a)), b_ub=np.concatenate((upper, -lower)),
                      bounds=[(None, None)] * 3, method='highs')
        assert res.status == 0
        assert -res.fun == pytest.approx(np.max(images @ direction), rel=1e-9, abs=1e-9)
    rows = images @ a.T
    assert np.all(rows >= lower - 1e-12) and np.all(rows <= upper + 1e-12)
    outside = corners * 1.001
    rows_out = (outside @ w.T) @ a.T
    assert np.all(np.any((rows_out < lower) | (rows_out > upper), axis=1))


def test_rate_change_bound_is_the_torque_authority():
    """The bound is tau U/I for tau >> Ts and Ts U/I for the ideal loop (omega at rest)."""
    u_min, u_max = SETTINGS['torque_min'], SETTINGS['torque_max']
    low, high = rate_change_bounds(1.0, TS, u_min, u_max, QUAD.inertia, np.zeros(3))
    np.testing.assert_allclose(high, 1.0 * u_max / QUAD.inertia, rtol=TS)
    low0, high0 = rate_change_bounds(0.0, TS, u_min, u_max, QUAD.inertia, np.zeros(3))
    np.testing.assert_allclose(high0, TS * u_max / QUAD.inertia, rtol=1e-12)
    np.testing.assert_allclose(low0, TS * u_min / QUAD.inertia, rtol=1e-12)


@pytest.mark.parametrize('tau_s, solver', [(0.03, 'daqp'), (0.0, 'daqp'), (0.03, 'osqp')])
def test_plans_satisfy_the_rate_command_and_torque_bounds(tau_s, solver):
    """
    Every step of case 2: the plan keeps its bounds at the attitudes the QP used.

    W^-1(Phi_i) Phi_dot_i within the rate box at k+1..k+Np, the commands within it, and
    the change of rate per period within what the torque allows; the returned torque
    within its bounds and finite.
    """
    settings = SETTINGS.replace(rate_loop_tau_s=[tau_s] * 3, solver=solver)
    if solver == 'osqp':  # OSQP meets 1e-6 at the paper's horizon (docs/autopilot_controller.md)
        settings = settings.replace(**PAPER_HORIZONS)
    controller = make_controller('flmpc_rate', settings, QUAD)
    vehicle = AutopilotVehicle('first_order', tau_s=0.03, quad=QUAD, settings=settings)
    rate_min, rate_max = settings['rate_min'], settings['rate_max']
    a, _, _ = lag_discretization(tau_s, TS)
    tolerance = 1e-6 if solver == 'daqp' else 1e-3
    active = 0
    for k in range(150):
        controller.set_timing(0.0, 0.0, now_s=k * TS)
        torque, info = controller.step(vehicle.state, [0.2, 0.8, 1.3])
        assert not info.fallback_used
        _, _, _, w_inv, rates, _ = controller.linearization
        euler_rates = controller.trajectory[1:, 1::2]
        planned_rates = np.einsum('iab,ib->ia', w_inv[1:], euler_rates)
        assert np.all(planned_rates <= rate_max + tolerance)
        assert np.all(planned_rates >= rate_min - tolerance)
        commands = controller.planned_commands
        assert np.all(commands <= rate_max + tolerance)
        assert np.all(commands >= rate_min - tolerance)
        starts = np.vstack((rates[0], planned_rates[:controller.nc - 1]))
        low, high = rate_change_bounds(tau_s, TS, settings['torque_min'],
                                       settings['torque_max'], QUAD.inertia, rates[:controller.nc])
        assert np.all(commands - starts <= high + tolerance)
        assert np.all(commands - starts >= low - tolerance)
        at_bound = np.abs(np.vstack((planned_rates, commands))) >= rate_max - 1e-6
        active += np.any(at_bound)
        assert np.all(np.isfinite(torque))
        assert np.all(torque <= settings['torque_max']) and np.all(
            torque >= settings['torque_min'])
        vehicle.command(rates_frd=info.predicted_rates)
        vehicle.step(TS)
    assert active > 10  # the rate bounds were reached: the test exercised them


def test_outputs_stay_finite_near_the_singularity():
    controller = make_controller('flmpc_rate', SETTINGS, QUAD)
    torque, info = controller.step([0.3, math.radians(89.9), 0.0, 1.4, -1.4, 1.4],
                                   [0.0, 0.0, 0.0])
    assert np.all(np.isfinite(torque)) and np.all(np.isfinite(info.predicted_rates))
    assert np.all(np.isfinite(info.predicted_attitude))
    assert np.all(np.abs(info.predicted_rates) <= SETTINGS['rate_max'])


def test_set_timing_refuses_non_finite_and_counts_negative_ages():
    controller = make_controller('flmpc_rate', SETTINGS, QUAD)
    with pytest.raises(ValueError, match='finite'):
        controller.set_timing(math.nan, 0.02)
    controller.set_timing(-0.01, 0.02)
    controller.step(np.zeros(6), np.zeros(3))
    report = controller.timing_report()
    assert report['state_age_s'] == 0.0 and report['clock_faults'] == 1
    controller.step(np.zeros(6), np.zeros(3))  # no set_timing: the parameter's delay
    assert controller.timing_report()['link_delay_s'] == 0.02


def test_attitude_target_lies_at_the_lookahead():
    """predicted_attitude = the plan's attitude target_lookahead_s after the state."""
    for lookahead in (0.0, 0.035, 0.1):
        settings = SETTINGS.replace(target_lookahead_s=lookahead)
        controller = make_controller('flmpc_rate', settings, QUAD)
        controller.set_timing(0.0, 0.0, now_s=0.0)
        _, info = controller.step([0.0, 0.0, 0.0, 0.5, -0.5, 0.5], [0.3, -0.2, 0.4])
        angles = controller.trajectory[:, 0::2]
        times = np.arange(len(angles)) * TS
        expected = [np.interp(lookahead, times, angles[:, i]) for i in range(3)]
        np.testing.assert_allclose(info.predicted_attitude, expected, atol=1e-12)


# ----- the in-process matrix (issue 14's acceptance) ----------------------------------------

MATRIX_DURATION_S = 4.0  # the slowest cell settles in about half of it
MATRIX_SETTINGS = autopilot_settings()
# 50 Hz telemetry for every cell (the runtime allows one rate; 25 and 250 Hz for case 2 below)
MATRIX = cells(telemetry_hz=(50.0,)) + cells(telemetry_hz=(25.0, 250.0), scenarios=('case2',),
                                             latencies=(0.05,))


@pytest.mark.parametrize('cell', MATRIX, ids=lambda cell: ' '.join(cell.label.split()))
def test_matrix_cell_meets_the_acceptance(cell):
    """
    Meet issue 14's acceptance in one cell of the matrix.

    No divergence; within 0.02 rad at the end; no sample > 1 % over the rate bound;
    case 2 with tau <= 30 ms and latency <= 50 ms settles within 1.5 x the lockstep times.
    One parameter set for every cell: config/flmpc.yaml with rate_margin 0.15 rad/s
    (``autopilot_settings``), and the true mean latency as the link delay (what a
    bridge measures). Seeds fixed per cell.
    """
    row = run_cell(cell, 'flmpc_rate', MATRIX_SETTINGS, QUAD, duration_s=MATRIX_DURATION_S)
    failures = acceptance_failures(cell, row)
    assert not row['diverged'] and row['converged'], format_row(cell, row)
    assert not failures, format_row(cell, row) + ' ' + '; '.join(failures)


def test_run_autopilot_loop_sends_nothing_before_the_first_state():
    """With a 100 ms downlink the first command leaves when the first state arrives."""
    controller = make_controller('flmpc_rate', SETTINGS, QUAD)
    vehicle = AutopilotVehicle('ideal', quad=QUAD, settings=SETTINGS)
    result = run_autopilot_loop(controller, vehicle, [0.1, 0.0, 0.0], 0.3,
                                downlink=DelayLine(0.1), uplink=DelayLine(0.0))
    assert result.steps == 20
    assert np.all(result.state[:100, 3:6] == 0.0)
    assert Cell('ideal', 0.0, 0.1, 50.0, 'issue').label.startswith('issue')


def test_rate_margin_backs_off_the_planned_and_commanded_rates():
    """rate_margin (rad/s): the plan's rates and the commands keep the backed-off bounds."""
    settings = SETTINGS.replace(rate_margin=[0.2, 0.3, 0.1])
    controller = make_controller('flmpc_rate', settings, QUAD)
    vehicle = AutopilotVehicle('first_order', tau_s=0.025, quad=QUAD, settings=settings)
    high = settings['rate_max'] - [0.2, 0.3, 0.1]
    peak = np.zeros(3)
    for k in range(100):
        controller.set_timing(0.0, 0.0, now_s=k * TS)
        _, info = controller.step(vehicle.state, [0.2, 0.8, 1.3])
        _, _, _, w_inv, _, _ = controller.linearization
        planned = np.einsum('iab,ib->ia', w_inv[1:], controller.trajectory[1:, 1::2])
        assert np.all(np.abs(planned) <= high + 1e-6)
        assert np.all(np.abs(info.predicted_rates) <= high + 1e-9)
        peak = np.maximum(peak, np.abs(info.predicted_rates))
        vehicle.command(rates_frd=info.predicted_rates)
        vehicle.step(TS)
    np.testing.assert_allclose(peak, high, atol=1e-6)  # and it uses all of them
    np.testing.assert_allclose(controller.margin, [0.2, 0.3, 0.1])


def test_euler_rate_derivative_is_the_time_derivative_of_w():
    """W_dot omega equals (W(Phi + h Phi_dot) - W(Phi - h Phi_dot)) / 2h omega."""
    from flmpc_ros.core.controllers.autopilot import euler_rate_derivative
    from flmpc_ros.core.model import dynamics_coefficients
    states = np.array([[0.3, -0.7, 1.0, 1.2, -0.4, 0.9], [-1.1, 1.2, -2.0, -0.3, 1.4, -1.5]])
    exact = euler_rate_derivative(states, np.array(dynamics_coefficients(QUAD.inertia)))
    for state, value in zip(states, exact):
        phi, theta, omega = state[0], state[1], state[3:6]
        euler = euler_rate_matrix(phi, theta) @ omega
        h = 1e-6
        ahead = euler_rate_matrix(phi + h * euler[0], theta + h * euler[1])
        behind = euler_rate_matrix(phi - h * euler[0], theta - h * euler[1])
        np.testing.assert_allclose(value, (ahead - behind) @ omega / (2 * h), atol=1e-7)


def test_the_soft_bound_twin_plans_with_the_same_rate_loop_model():
    """The fallback plans on the model the main QP plans on: the dead time shortened once."""
    settings = SETTINGS.replace(rate_loop_tau_s=[0.04, 0.04, 0.12],
                                rate_loop_tau2_s=[0.02, 0.02, 0.1],
                                rate_loop_delay_s=[0.02, 0.02, 0.06], rate_loop_uncertainty=1.0)
    controller = make_controller('flmpc_rate', settings, QUAD)
    # the delay taken at its short end, delay / (1 + uncertainty), as the class says
    np.testing.assert_allclose(controller.model.delay_s, [0.01, 0.01, 0.03])
    for owner in (controller, controller.relaxed):
        assert owner.model == controller.model
        assert owner.nominal_model.delay_s == (0.02, 0.02, 0.06)
        np.testing.assert_array_equal(owner.delay_steps, controller.delay_steps)
    report = controller.estimator_report()
    np.testing.assert_allclose(report['rate_loop_model']['rate_loop_delay_s'], [0.02, 0.02, 0.06])
    planned = report['rate_loop_planned_model']
    np.testing.assert_allclose(planned['rate_loop_delay_s'], [0.01, 0.01, 0.03])


# ----- the short lags: a model known to within 4x each way ----------------------------------

def step_time_63(tau1, tau2, delay, duration=1.0):
    """Return when d + two lags in series reach 63 % of a unit step (scipy's step response)."""
    t, response = signal.step(signal.lti([1.0], np.polymul([tau1, 1.0], [tau2, 1.0])),
                              T=np.linspace(0.0, duration, 20001))
    return delay + np.interp(1.0 - math.exp(-1.0), response, t)   # rising: monotone


def test_short_lags_plan_on_the_short_end_and_the_reference_on_the_long_end():
    """short_lags: the plan's lags and dead time / (1 + u), T_ref (1 + u) times the model's."""
    given = {'rate_loop_tau_s': [0.04, 0.05, 0.12], 'rate_loop_tau2_s': [0.02, 0.01, 0.1],
             'rate_loop_delay_s': [0.02, 0.02, 0.04], 'rate_loop_uncertainty': 3.0}
    nominal = make_controller('flmpc_rate', SETTINGS.replace(**given), QUAD)
    short = make_controller('flmpc_rate', SETTINGS.replace(
        **given, **{'flmpc_rate.short_lags': True}), QUAD)
    np.testing.assert_allclose(nominal.model.tau1_s, given['rate_loop_tau_s'])
    for owner in (short, short.relaxed):
        np.testing.assert_allclose(owner.model.tau1_s, np.divide(given['rate_loop_tau_s'], 4))
        np.testing.assert_allclose(owner.model.tau2_s, np.divide(given['rate_loop_tau2_s'], 4))
        np.testing.assert_allclose(owner.model.delay_s, np.divide(given['rate_loop_delay_s'], 4))
    factor = SETTINGS['flmpc_rate.reference_factor']
    axes = list(zip(given['rate_loop_tau_s'], given['rate_loop_tau2_s'],
                    given['rate_loop_delay_s']))
    # short lags: the long end's 63 % time (the whole dead time); as given: the planned one
    np.testing.assert_allclose(short.reference_time,
                               [factor * 4.0 * step_time_63(*axis) for axis in axes], atol=2e-4)
    np.testing.assert_allclose(nominal.reference_time,
                               [factor * 4.0 * step_time_63(t1, t2, d / 4.0)
                                for t1, t2, d in axes], atol=2e-4)


ROBUSTNESS_CELL = Cell('px4_like', 0.0, 0.02, 50.0, 'issue', 0.3, 0.03)


def test_robust_setting_converges_behind_a_loop_four_times_slower_than_assumed():
    """The robust setting with the model 4x too fast: converged, <= 3 crossings per axis."""
    row = run_cell(ROBUSTNESS_CELL, 'flmpc_rate', MATRIX_SETTINGS, QUAD, ratio=4.0,
                   overrides=robust_overrides())
    assert row['converged'] and row['rate_violations'] == 0, format_robustness(
        {'setting': 'robust', 'scenario': 'issue', 'ratio': 4.0, **row})


def test_robust_setting_does_not_ring_behind_a_loop_four_times_faster_than_assumed():
    """
    The model 4x too slow: the identified setting rings, the robust one approaches.

    Roll and pitch settle within the run's 20 s (about 14 s), yaw is still approaching
    (it settles in about 48 s: flmpc-bench autopilot --robustness); no axis crosses zero
    more than 3 times, and the yaw error shrinks over the last 10 s.
    """
    ringing = run_cell(ROBUSTNESS_CELL, 'flmpc_rate', MATRIX_SETTINGS, QUAD, ratio=0.25)
    assert max(ringing['crossings'][axis] for axis in ('roll', 'pitch')) > MAX_CROSSINGS
    settings = identified_settings(ROBUSTNESS_CELL, MATRIX_SETTINGS, 0.25).replace(
        **robust_overrides())
    x0, setpoint = scenario_setpoint('issue')
    result = fly_cell(ROBUSTNESS_CELL, 'flmpc_rate', settings, QUAD, 20.0)
    row = measure(result, x0, setpoint, settings['rate_max'])
    assert max(row['crossings'].values()) <= MAX_CROSSINGS, row['crossings']
    final = row['final_error_per_axis_rad']
    assert final['roll'] < CONVERGED_BAND_RAD and final['pitch'] < CONVERGED_BAND_RAD, final
    yaw_error = np.abs(wrap_angle(result.state[:, 2] - setpoint[2]))
    halfway = np.searchsorted(result.t, 10.0)
    assert np.all(np.diff(yaw_error[halfway:]) <= 1e-4), 'the yaw error grew'
    assert yaw_error[-1] < 0.5 * yaw_error[halfway]


UNFITTED_PX4 = load_controller_settings(config_dir() / ROBUST_FILE,
                                        {'controller_type': 'flmpc_rate'})


def test_the_unfitted_px4_file_is_the_fit_of_px4_s_default_loop():
    """config/rate_loop_px4_default.yaml: flmpc-identify's fit of the y0.3 / 30 ms vehicle."""
    (tau1, tau2, delay), _, peak_gain = identified_model(0.3, 0.03)
    np.testing.assert_allclose(UNFITTED_PX4['rate_loop_tau_s'], tau1, atol=1e-3)
    np.testing.assert_allclose(UNFITTED_PX4['rate_loop_tau2_s'], tau2, atol=1e-3)
    np.testing.assert_allclose(UNFITTED_PX4['rate_loop_delay_s'], delay, atol=1e-3)
    margin = margin_for_peak_gain(peak_gain, UNFITTED_PX4['rate_min'], UNFITTED_PX4['rate_max'])
    np.testing.assert_allclose(UNFITTED_PX4['rate_margin'], margin, atol=5e-3)


def test_the_unfitted_px4_file_converges_behind_a_slower_px4_loop():
    """The file as shipped behind the y0.6 / 40 ms loop at 50 ms: converged, within bounds."""
    cell = Cell('px4_like', 0.0, 0.05, 50.0, 'case2', 0.6, 0.04)
    x0, setpoint = scenario_setpoint('case2')
    result = fly_cell(cell, 'flmpc_rate', UNFITTED_PX4, QUAD, 20.0)
    row = measure(result, x0, setpoint, UNFITTED_PX4['rate_max'])
    assert row['converged'] and row['rate_violations'] == 0, (row['crossings'],
                                                              row['final_error_rad'])
