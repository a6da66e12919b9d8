"""
The per-axis rate-loop model and its identification (flmpc_ros.core.rate_loop).

References: scipy.signal.lsim of e^(-d s) / ((tau1 s + 1)(tau2 s + 1)) with the angle as
its integral, the closed-form step response by brentq, and logs made here with known truth.
"""

from flmpc_ros.core.rate_loop import (
    extended_model, lag_input, RateLoopIdentifier, RateLoopModel, step_response, step_time)
import numpy as np
import pytest
from scipy import signal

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
