"""
The per-axis rate-loop model and its identification (flmpc_ros.core.rate_loop).

References: scipy.signal.lsim of e^(-d s) / ((tau1 s + 1)(tau2 s + 1)) with the angle as
its integral (the online model's G(s) too), scipy's least_squares for
the step-by-step fit, the closed-form step response by brentq, and logs made here with known truth.
The peak gain against the L1 norm of a second-order loop's impulse response in closed form:
its step response overshoots by M = exp(-pi zeta / sqrt(1 - zeta^2)), then by M^2 below,
M^3 above, and so on, so it travels 1 + 2 M + 2 M^2 + ... = (1 + M) / (1 - M).
"""

import math

from flmpc_ros.core.model import gyroscopic_coupling
from flmpc_ros.core.rate_loop import (
    axis_data, axis_fit, axis_peak_gain, axis_residual, extended_model, lag_input,
    margin_for_peak_gain, OnlineModel, RateLoopIdentifier, RateLoopModel, step_response,
    step_time, StepwiseFit)
import numpy as np
import pytest
from scipy import signal
from scipy.optimize import least_squares

TS = 0.01


@pytest.mark.parametrize('tau1, tau2, delay', [(0.03, 0.0, 0.0), (0.035, 0.035, 0.01),
                                               (0.13, 0.05, 0.06), (0.0, 0.0, 0.02)])
def test_extended_model_matches_the_continuous_loop(tau1, tau2, delay):
    """Ad, Bd over 60 steps of a held-then-changed command vs lsim of the transfer function."""
    model = RateLoopModel((tau1,) * 3, (tau2,) * 3, (delay,) * 3)
    ad, bd, steps = extended_model(model, TS)
    commands = np.where(np.arange(60) < 20, 1.0, -0.5)
    zeta = np.zeros(ad.shape[0])
    angle, rate = [], []
    for command in commands:
        zeta = ad @ zeta + bd @ np.full(3, command)
        angle.append(zeta[0])
        rate.append(zeta[1])
    t = np.arange(6001) * 1e-4
    index = np.arange(len(t))
    start, switch = round(delay / 1e-4), round((0.2 + delay) / 1e-4)
    u = np.where(index < switch, 1.0, -0.5) * (index >= start)   # held between samples
    if tau1 == 0.0 and tau2 == 0.0:
        exact_rate = u
    else:
        den = np.polymul([tau1, 1.0], [tau2, 1.0]) if tau2 else [tau1, 1.0]
        exact_rate = signal.lsim(signal.lti([1.0], den), u, t, interp=False)[1]
    exact_angle = np.concatenate(([0.0], np.cumsum(0.5 * (exact_rate[1:] + exact_rate[:-1])
                                                   * 1e-4)))
    if tau1 == 0.0 and tau2 == 0.0:   # a held rate: its integral is the left sum
        exact_angle = np.concatenate(([0.0], np.cumsum(exact_rate[:-1] * 1e-4)))
    sample = np.round(np.arange(1, 61) * TS / 1e-4).astype(int)
    np.testing.assert_allclose(angle, exact_angle[sample], atol=2e-5)
    if tau1 or tau2:
        np.testing.assert_allclose(rate, exact_rate[sample], atol=2e-4)
    assert steps == [int(round(delay / TS))] * 3


def test_time_to_63_is_where_the_step_response_is_63_percent():
    for tau1, tau2, delay in [(0.03, 0.0, 0.0), (0.034, 0.034, 0.008), (0.2, 0.05, 0.04)]:
        t63 = step_time(tau1, tau2, delay)
        assert float(step_response(t63, tau1, tau2, delay)) == pytest.approx(1 - np.exp(-1))
    assert RateLoopModel((0.03,) * 3).time_to_63() == pytest.approx([0.03] * 3)


def test_lag_input_is_the_commands_through_the_second_lag():
    """Two commands held in turn through tau2, against lsim; the base before the first."""
    effect = [np.array([0.1, 0.3])] * 3
    commands = np.array([[1.0, 1.0, 1.0], [-1.0, 0.0, 2.0]])
    tau2 = (0.05, 0.05, 0.0)
    times = np.array([0.05, 0.2, 0.35, 0.5])
    out = lag_input(effect, commands, times, tau2, base=np.array([0.2, 0.2, 0.2]))
    t = np.arange(0.0, 0.5 + 1e-9, 1e-4)
    for axis in range(2):
        u = np.where(t < 0.1, 0.2, np.where(t < 0.3, 1.0, commands[1, axis]))
        lag = signal.StateSpace([[-20.0]], [[20.0]], [[1.0]], [[0.0]])  # x' = (u - x) / 0.05
        exact = signal.lsim(lag, u, t, X0=[0.2])[1]
        np.testing.assert_allclose(out[:, axis], np.interp(times, t, exact), atol=2e-3)
    np.testing.assert_allclose(out[:, 2], [0.2, 1.0, 2.0, 2.0])


def loop_log(truth, seconds=6.0, hold=1.0, seed=1, noise=0.005):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1e-3)
    setpoint = rng.uniform(-1.0, 1.0, (int(seconds / hold) + 1, 3))[(t // hold).astype(int)]
    rate = np.empty_like(setpoint)
    for axis in range(3):
        tau1, tau2, delay = truth[axis]
        den = np.polymul([tau1, 1.0], [tau2, 1.0])
        delayed = np.interp(t - delay, t, setpoint[:, axis], left=setpoint[0, axis])
        rate[:, axis] = signal.lsim(signal.lti([1.0], den), delayed, t)[1]
    rate += rng.normal(0.0, noise, rate.shape)
    return t[::10], setpoint[::10], rate[::10]


def test_identifier_guards_and_confidence():
    """Non-finite samples counted, no fit without excitation, a confident fit near the truth."""
    prior = RateLoopModel((0.025,) * 3)
    identifier = RateLoopIdentifier(prior)
    identifier.add_rate(0.0, [np.nan, 0.0, 0.0])
    identifier.add_setpoint(0.0, [0.0, np.inf, 0.0])
    assert identifier.rejected_samples == 2
    for k in range(400):                      # a setpoint that never moves: nothing learnt
        identifier.add_setpoint(k * 0.01, np.zeros(3))
        identifier.add_rate(k * 0.01, np.zeros(3))
        assert not identifier.update(k * 0.01)
    assert identifier.model == prior and not any(identifier.confident)
    truth = [(0.03, 0.01, 0.02), (0.05, 0.02, 0.01), (0.15, 0.1, 0.04)]
    identifier.reset()
    t, setpoint, rate = loop_log(truth)
    changed = False
    for k in range(len(t)):
        identifier.add_setpoint(t[k], setpoint[k])
        identifier.add_rate(t[k], rate[k])
        changed |= identifier.update(t[k])
    assert changed and all(identifier.confident)
    fitted = identifier.model.time_to_63()
    expected = RateLoopModel(*zip(*truth)).time_to_63()
    np.testing.assert_allclose(fitted, expected, rtol=0.15)
    report = identifier.report()
    assert report['rate_loop_confident'] == [True] * 3 and report['rate_loop_fits_run'] >= 3
    assert np.all(identifier.uncertainty(1.0) >= 0.25)


def _stepped_log(system, seed=1, steps=40, hold_s=1.5, dt=0.004, noise=0.0):
    """Return (t, setpoint, rate) of ``system`` flown through random held steps."""
    rng = np.random.default_rng(seed)
    setpoint = np.repeat(rng.uniform(-0.8, 0.8, steps), int(round(hold_s / dt)))
    t = np.arange(setpoint.size) * dt
    rate = signal.lsim(system, setpoint, t, interp=False)[1]
    return t, setpoint, rate + noise * rng.standard_normal(rate.size)


def _second_order(zeta, wn=30.0):
    return signal.lti([wn ** 2], [1.0, 2.0 * zeta * wn, wn ** 2])


def _closed_form_peak_gain(zeta):
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    return (1.0 + overshoot) / (1.0 - overshoot)


@pytest.mark.parametrize('zeta', [0.3, 0.5, 0.7])
def test_peak_gain_of_a_second_order_loop_is_its_closed_form_or_a_little_more(zeta):
    """Without noise G within 3 % of the truth, and above it."""
    t, setpoint, rate = _stepped_log(_second_order(zeta))
    ratio = axis_peak_gain(t, setpoint, t, rate) / _closed_form_peak_gain(zeta)
    assert 1.0 <= ratio < 1.03


@pytest.mark.parametrize('zeta', [0.3, 0.5, 0.7])
def test_noise_makes_the_peak_gain_high_never_low(zeta):
    """0.01 rad/s of noise on the rate: G over the truth (the safe side), by < 12 %."""
    t, setpoint, rate = _stepped_log(_second_order(zeta), seed=2, noise=0.01)
    ratio = axis_peak_gain(t, setpoint, t, rate) / _closed_form_peak_gain(zeta)
    assert 1.0 <= ratio < 1.12


def test_a_lag_has_a_peak_gain_of_about_one_and_little_margin():
    """G = 1 for a lag; the smoothing rounds its response's jump at t = 0: a few % high."""
    t, setpoint, rate = _stepped_log(signal.lti([1.0], [0.03, 1.0]))
    gain = axis_peak_gain(t, setpoint, t, rate)
    assert 1.0 <= gain < 1.06
    assert np.all(margin_for_peak_gain([gain] * 3, [-1.5] * 3, [1.5] * 3) < 0.09)


def test_margin_for_a_peak_gain_is_the_bound_times_one_minus_its_inverse():
    np.testing.assert_allclose(margin_for_peak_gain([1.25, 2.0, 0.9], [-1.0, -2.0, -1.5],
                                                    [1.5, 1.0, 1.5]), [0.2, 0.5, 0.0])


def test_a_log_too_short_or_still_has_no_peak_gain():
    t, setpoint, rate = _stepped_log(_second_order(0.5), steps=3)
    assert axis_peak_gain(t, setpoint, t, rate) is None  # shorter than three responses
    t = np.arange(0.0, 30.0, 0.01)
    assert axis_peak_gain(t, np.zeros_like(t), t, np.zeros_like(t)) is None


ONLINE_CASES = [(0.02, 1.0, 0.0, 0.0, 0.3), (0.059, 0.71, 0.009, 0.18, 0.56),
                (0.03, 2.5, 0.01, 0.5, 0.05), (0.1, 0.3, 0.02, 0.9, 2.0)]


def _online_lti(pair, damping, gain, dipole):
    """Return the online model's G(s) without its dead time as a scipy system."""
    return signal.lti([dipole * (1.0 + gain), 1.0],
                      np.polymul([pair ** 2, 2.0 * damping * pair, 1.0], [dipole, 1.0]))


@pytest.mark.parametrize('params', ONLINE_CASES)
def test_online_model_is_lsim_of_its_transfer_function_held(params):
    """Its response to a held random setpoint against lsim (zero-order hold), dead time on."""
    pair, damping, delay, gain, dipole = params
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 3.0, 1e-3)
    setpoint = np.repeat(rng.uniform(-1.0, 1.0, 30), 100)
    delayed = np.interp(t - delay, t, setpoint, left=setpoint[0])
    exact = signal.lsim(_online_lti(pair, damping, gain, dipole), delayed, t, interp=False)[1]
    np.testing.assert_allclose(OnlineModel.simulate(t, setpoint, params), exact, atol=1e-8)


@pytest.mark.parametrize('params', ONLINE_CASES)
def test_online_model_step_time_peak_gain_and_lags_against_scipy(params):
    """The 63 % time and the step's total variation on scipy's step; the pair's own lags."""
    pair, damping, delay, gain, dipole = params
    system = _online_lti(pair, damping, gain, dipole)
    t = np.linspace(0.0, 1.0, 100001)          # the rise, on a 10 us grid
    _, step = signal.step(system, T=t)
    first = np.flatnonzero(step >= 1.0 - np.exp(-1.0))[0]
    assert OnlineModel.step_time(params) == pytest.approx(delay + t[first], abs=2e-4)
    t = np.linspace(0.0, 40.0, 200001)         # the whole response, the dipole's tail too
    _, step = signal.step(system, T=t)
    variation = float(np.sum(np.abs(np.diff(np.concatenate(([0.0], step))))))
    assert OnlineModel.peak_gain(params) == pytest.approx(variation, rel=1e-3)
    tau1, tau2 = OnlineModel.lags(params)
    pair_alone = signal.lti([1.0], [pair ** 2, 2.0 * damping * pair, 1.0])
    if damping >= 1.0:   # two real lags with the pair's roots
        np.testing.assert_allclose(sorted(-1.0 / np.real(pair_alone.poles)), [tau2, tau1])
    else:
        assert tau1 == tau2 == pair


def _online_log(params, seconds=8.0, rate_hz=50.0, noise=0.005, seed=3):
    """(t, setpoint, t_rate, rate) of the online model flown through held steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1e-3)
    setpoint = np.repeat(rng.uniform(-0.8, 0.8, int(seconds / 0.4) + 1), 400)[:len(t)]
    rate = OnlineModel.simulate(t, setpoint, params) + rng.normal(0.0, noise, len(t))
    every = int(round(1.0 / (rate_hz * 1e-3)))
    return t[::10], setpoint[::10], t[::every], rate[::every]


ONLINE_TRUTH = (0.04, 0.5, 0.01, 0.2, 0.4)   # 18 % overshoot and a dipole's tail


def test_stepwise_fit_reaches_least_squares_one_bounded_step_at_a_time():
    """The step-by-step fit ends where least_squares does; a step costs 12 residuals at most."""
    t_sp, setpoint, t_rate, rate = _online_log(ONLINE_TRUTH)
    data = axis_data(t_sp, setpoint, t_rate, rate)
    residual = axis_residual(data, OnlineModel)
    calls = []

    def counted(params):
        calls.append(1)
        return residual(params)
    guess = OnlineModel.GUESSES[0]
    fit = StepwiseFit(counted, guess, OnlineModel.LOWER, OnlineModel.UPPER, max_iterations=200)
    steps = 0
    while True:
        before = len(calls)
        done = fit.step()
        steps += 1
        # a Jacobian (5), two trials, and the Jacobian at the solution on the last step
        assert len(calls) - before <= 5 + 2 + (5 if done else 0)
        if done:
            break
    reference = least_squares(residual, guess, bounds=(OnlineModel.LOWER, OnlineModel.UPPER),
                              x_scale=0.05)
    assert fit.cost == pytest.approx(reference.cost, rel=1e-4)
    np.testing.assert_allclose(fit.params, reference.x, rtol=0.02, atol=1e-3)
    assert steps < 200


def _identify(identifier, t_sp, setpoint, t_rate, rate):
    """Feed a log to the identifier as a controller would, one update per rate sample."""
    index = 0
    for time, value in zip(t_rate, rate):
        while index < len(t_sp) and t_sp[index] <= time:
            identifier.add_setpoint(t_sp[index], np.broadcast_to(setpoint[index], (3,)))
            index += 1
        identifier.add_rate(time, np.broadcast_to(value, (3,)))
        identifier.update(time)


def test_online_identifier_times_an_overshooting_loop_and_its_peak_gain():
    """A loop with 18 % overshoot at 50 Hz: its time, its peak gain, the plan's lags on it."""
    t_sp, setpoint, t_rate, rate = _online_log(ONLINE_TRUTH)
    identifier = RateLoopIdentifier(RateLoopModel((0.025,) * 3))
    _identify(identifier, t_sp, setpoint, t_rate, rate)
    assert all(identifier.confident)
    np.testing.assert_allclose(identifier.model.time_to_63(),
                               OnlineModel.step_time(ONLINE_TRUTH), rtol=0.05)
    t = np.linspace(0.0, 40.0, 200001)
    pair, damping, _, gain, dipole = ONLINE_TRUTH
    _, step = signal.step(_online_lti(pair, damping, gain, dipole), T=t)
    assert step.max() > 1.15
    variation = float(np.sum(np.abs(np.diff(np.concatenate(([0.0], step))))))
    np.testing.assert_allclose(identifier.peak_gains(), variation, rtol=0.05)
    for fit in identifier.fits:
        assert len(fit.online) == 5
        assert step_time(*fit.planned()) == pytest.approx(fit.time_to_63_s, rel=1e-6)


def test_the_prior_starts_the_fit_from_its_own_lags():
    """Two lags: the pair with their roots and the delay; one lag tau: a damped pair of tau / 2."""
    prior = RateLoopModel((0.05, 0.03, 0.02), (0.02, 0.0, 0.0), (0.01, 0.0, 0.005))
    guess = OnlineModel.from_prior(prior, 0)
    np.testing.assert_allclose(OnlineModel.lags(guess), (0.05, 0.02))
    assert guess[2] == 0.01
    assert OnlineModel.from_prior(prior, 1)[:3] == pytest.approx((0.015, 1.0, 0.0))
    without_dipole = (*OnlineModel.from_prior(prior, 1)[:3], 0.0, 0.5)
    assert OnlineModel.step_time(without_dipole) == pytest.approx(1.07 * 0.03, rel=0.01)
    for axis in range(3):
        guess = np.array(OnlineModel.from_prior(prior, axis))
        assert np.all(guess >= OnlineModel.LOWER) and np.all(guess < OnlineModel.UPPER)


def test_axis_fit_of_the_online_model_reports_its_parameters_and_time():
    """axis_fit with OnlineModel: the truth's parameters, its pair's lags, the whole 63 % time."""
    t_sp, setpoint, t_rate, rate = _online_log(ONLINE_TRUTH, noise=0.0)
    data = axis_data(t_sp, setpoint, t_rate, rate)
    residual = axis_residual(data, OnlineModel)
    solution = least_squares(residual, OnlineModel.GUESSES[1],
                             bounds=(OnlineModel.LOWER, OnlineModel.UPPER))
    fit = axis_fit(data, solution.x, solution.cost, solution.jac, OnlineModel)
    np.testing.assert_allclose(fit.online, ONLINE_TRUTH, rtol=0.02, atol=1e-3)
    assert (fit.tau1_s, fit.tau2_s) == pytest.approx(OnlineModel.lags(ONLINE_TRUTH), rel=0.02)
    assert fit.time_to_63_s == pytest.approx(OnlineModel.step_time(ONLINE_TRUTH), rel=0.01)
    assert len(fit.std) == 5 and fit.relative_uncertainty() < 0.01
    assert fit.as_dict()['dipole_gain'] == pytest.approx(0.2, rel=0.02)


def _coupled_log(taus, inertia, seconds=8.0, seed=5):
    """
    (t, setpoints, rates) of three P rate loops on a rigid body: w' = (u - w) / tau + sigma.

    Each loop's controller acts on its rate error: its setpoint response is 1 / (1 + tau s)
    and it rejects the gyroscopic acceleration sigma(w) as (1 - T) / s, without_coupling's
    premise, exactly.
    """
    rng = np.random.default_rng(seed)
    dt = 1e-3
    t = np.arange(0.0, seconds, dt)
    setpoint = np.repeat(rng.uniform(-2.0, 2.0, (int(seconds / 0.5) + 1, 3)), 500, axis=0)
    rates = np.zeros((len(t), 3))
    for k in range(1, len(t)):
        w = rates[k - 1]
        sigma = gyroscopic_coupling(w, inertia)
        rates[k] = w + dt * ((setpoint[k - 1] - w) / taus + sigma)
    return t, setpoint[:len(t)], rates


def test_the_coupling_taken_out_recovers_each_loop_and_left_in_biases_it():
    """Fast rates on an unequal body: each 63 % time within 5 % only with the coupling out."""
    taus, inertia = np.array([0.06, 0.06, 0.12]), np.array([0.01, 0.01, 0.025])
    t, setpoint, rates = _coupled_log(taus, inertia)
    errors = {}
    for label, known in (('out', inertia), ('in', None)):
        identifier = RateLoopIdentifier(RateLoopModel((0.025,) * 3), inertia=known)
        for k in range(0, len(t), 10):
            identifier.add_setpoint(t[k], setpoint[k])
            identifier.add_rate(t[k], rates[k])
            identifier.update(t[k])
        assert all(identifier.confident), label
        errors[label] = np.abs(identifier.model.time_to_63() / taus - 1.0)
    assert np.all(errors['out'] < 0.05), errors
    assert np.max(errors['in']) > 2.0 * np.max(errors['out']), errors
