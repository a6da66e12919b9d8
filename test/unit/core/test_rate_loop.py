"""
The per-axis rate-loop model and its identification (flmpc_ros.core.rate_loop).

References: scipy.signal.lsim of e^(-d s) / ((tau1 s + 1)(tau2 s + 1)) with the angle as
its integral (with the online model's numerator 1 + zero s too), scipy's least_squares for
the step-by-step fit, the closed-form step response by brentq, and logs made here with known truth.
The peak gain against the L1 norm of a second-order loop's impulse response in closed form:
its step response overshoots by M = exp(-pi zeta / sqrt(1 - zeta^2)), then by M^2 below,
M^3 above, and so on, so it travels 1 + 2 M + 2 M^2 + ... = (1 + M) / (1 - M).
"""

import math

from flmpc_ros.core.rate_loop import (
    axis_data, axis_fit, axis_peak_gain, axis_residual, equal_lags, extended_model, lag_input,
    margin_for_peak_gain, prior_guess, RateLoopIdentifier, RateLoopModel, simulate_axis,
    step_response, step_time, StepwiseFit)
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


ZERO_CASES = [(0.03, 0.0, 0.0, 0.01), (0.15, 0.15, 0.005, 0.3), (0.1, 0.1, 0.03, 0.0),
              (0.08, 0.02, 0.01, 0.05)]


def _lti(tau1, tau2, zero):
    return signal.lti([zero, 1.0] if zero else [1.0], np.polymul([tau1, 1.0], [tau2, 1.0]))


@pytest.mark.parametrize('tau1, tau2, delay, zero', ZERO_CASES)
def test_step_response_and_time_with_a_zero_against_scipy(tau1, tau2, delay, zero):
    """(1 + zero s) e^(-d s) / lags: the closed form against scipy's step; t63 on it."""
    t = np.linspace(0.0, 1.5, 3001)
    _, exact = signal.step(_lti(tau1, tau2, zero), T=t)
    shifted = np.interp(t - delay, t, exact, left=0.0)
    np.testing.assert_allclose(step_response(t, tau1, tau2, delay, zero)[t > delay + 1e-3],
                               shifted[t > delay + 1e-3], atol=2e-3)
    t63 = step_time(tau1, tau2, delay, zero=zero)
    assert float(step_response(t63, tau1, tau2, delay, zero)) == pytest.approx(1 - np.exp(-1))


@pytest.mark.parametrize('tau1, tau2, delay, zero', ZERO_CASES)
def test_simulate_axis_with_a_zero_is_lsim_of_the_held_setpoint(tau1, tau2, delay, zero):
    """The fit's model on a held random setpoint against lsim (zero-order hold)."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 3.0, 1e-3)
    setpoint = np.repeat(rng.uniform(-1.0, 1.0, 30), 100)
    setpoint[:100] = 0.0
    delayed = np.interp(t - delay, t, setpoint, left=0.0)
    exact = signal.lsim(_lti(tau1, tau2, zero), delayed, t, interp=False)[1]
    np.testing.assert_allclose(simulate_axis(t, setpoint, tau1, tau2, delay, zero), exact,
                               atol=0.02)


def _overshooting_log(truth, seconds=8.0, rate_hz=50.0, noise=0.005, seed=3):
    """(t, setpoint, rate) of (1 + zero s) e^(-d s) / (1 + tau s)^2 flown through steps."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1e-3)
    setpoint = np.repeat(rng.uniform(-0.8, 0.8, int(seconds / 0.4) + 1), 400)[:len(t)]
    tau, delay, zero = truth
    delayed = np.interp(t - delay, t, setpoint, left=setpoint[0])
    rate = signal.lsim(_lti(tau, tau, zero), delayed, t, interp=False)[1]
    rate += rng.normal(0.0, noise, rate.shape)
    every = int(round(1.0 / (rate_hz * 1e-3)))
    return t[::10], setpoint[::10], t[::every], rate[::every]


def test_stepwise_fit_reaches_least_squares_one_bounded_step_at_a_time():
    """The step-by-step fit ends where least_squares does; a step costs 5 residuals at most."""
    t_sp, setpoint, t_rate, rate = _overshooting_log((0.12, 0.01, 0.2))
    data = axis_data(t_sp, setpoint, t_rate, rate)
    residual = axis_residual(data, equal_lags)
    calls = []

    def counted(params):
        calls.append(1)
        return residual(params)
    lower, upper = np.array([0.002, 0.0, 0.0]), np.array([2.0, 0.2, 0.5])
    guess = (0.05, 0.01, 0.03)
    fit = StepwiseFit(counted, guess, lower, upper, max_iterations=200)
    steps = 0
    while True:
        before = len(calls)
        done = fit.step()
        steps += 1
        # a Jacobian (3), two trials, and the Jacobian at the solution on the last step
        assert len(calls) - before <= 3 + 2 + (3 if done else 0)
        if done:
            break
    reference = least_squares(residual, guess, bounds=(lower, upper), x_scale=0.05)
    assert fit.cost == pytest.approx(reference.cost, rel=1e-6)
    np.testing.assert_allclose(fit.params, reference.x, rtol=0.02, atol=1e-3)
    assert steps < 200


def test_online_identifier_times_an_overshooting_loop_and_its_peak_gain():
    """A loop with 28 % overshoot at 50 Hz: its time, its peak gain, the plan's lags on it."""
    truth = (0.1, 0.01, 0.25)
    t_sp, setpoint, t_rate, rate = _overshooting_log(truth)
    identifier = RateLoopIdentifier(RateLoopModel((0.025,) * 3))
    index = 0
    for time, value in zip(t_rate, rate):
        while index < len(t_sp) and t_sp[index] <= time:
            identifier.add_setpoint(t_sp[index], [setpoint[index]] * 3)
            index += 1
        identifier.add_rate(time, [value] * 3)
        identifier.update(time)
    assert all(identifier.confident)
    true_t63 = step_time(truth[0], truth[0], truth[1], zero=truth[2])
    np.testing.assert_allclose(identifier.model.time_to_63(), true_t63, rtol=0.05)
    times = np.linspace(0.0, 3.0, 30001)
    _, response = signal.step(_lti(truth[0], truth[0], truth[2]), T=times)
    overshoot = response.max() - 1.0
    assert overshoot > 0.25
    variation = float(np.sum(np.abs(np.diff(response))))
    np.testing.assert_allclose(identifier.peak_gains(), variation, rtol=0.05)
    for fit in identifier.fits:
        assert fit.zero_s > fit.tau1_s          # an overshoot: the zero past the lags
        assert step_time(*fit.planned()) == pytest.approx(fit.time_to_63_s, rel=1e-6)


def test_prior_guess_of_one_lag_is_that_lag_exactly():
    """One lag tau as (tau, d, zero = tau): the same step response; two as their mean."""
    prior = RateLoopModel((0.03, 0.05, 0.02), (0.0, 0.0, 0.02), (0.0, 0.01, 0.0))
    t = np.linspace(0.0, 0.5, 501)
    for axis in (0, 1):
        tau1, tau2, delay, zero = equal_lags(prior_guess(prior, axis))
        np.testing.assert_allclose(step_response(t, tau1, tau2, delay, zero),
                                   step_response(t, prior.tau1_s[axis], 0.0,
                                                 prior.delay_s[axis]), atol=1e-12)
    assert prior_guess(prior, 2) == (0.02, 0.0, 0.0)


def test_axis_fit_of_the_online_model_reports_its_parameters_and_time():
    """axis_fit with equal_lags: tau1 = tau2, the zero kept, t63 of the whole model."""
    t_sp, setpoint, t_rate, rate = _overshooting_log((0.12, 0.01, 0.2), noise=0.0)
    data = axis_data(t_sp, setpoint, t_rate, rate)
    residual = axis_residual(data, equal_lags)
    solution = least_squares(residual, (0.1, 0.01, 0.1), bounds=([0.002, 0, 0], [2, 0.2, 0.5]))
    fit = axis_fit(data, solution.x, solution.cost, solution.jac, equal_lags)
    assert fit.tau1_s == fit.tau2_s and fit.zero_s == pytest.approx(0.2, rel=0.02)
    assert fit.time_to_63_s == pytest.approx(step_time(0.12, 0.12, 0.01, zero=0.2), rel=0.01)
    assert len(fit.std) == 3 and fit.relative_uncertainty() < 0.01
