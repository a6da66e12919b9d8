"""
flmpc_ros.bench.autopilot's reading of a rate loop from its open-loop steps.

Reference: the L1 norm of a second-order loop's impulse response in closed form. Its step
response overshoots by M = exp(-pi zeta / sqrt(1 - zeta^2)), then by M^2 below, M^3
above, and so on, so it travels 1 + 2 M + 2 M^2 + ... = (1 + M) / (1 - M) in all; scipy's
lsim gives the responses.
"""

import math

from flmpc_ros.bench.autopilot import step_peak_gain
import numpy as np
import pytest
from scipy import signal

HOLD = 400   # samples per held step
DT = 0.005   # s: 2 s per step, long enough for these loops to settle


def _stepped_log(system, steps):
    """Return (t, setpoints, rates) of ``system`` on every axis, flown through ``steps``."""
    setpoint = np.repeat(np.asarray(steps, dtype=float), HOLD)
    t = np.arange(setpoint.size) * DT
    _, rate, _ = signal.lsim(system, setpoint, t, interp=False)  # steps, held
    return t, np.repeat(setpoint[:, None], 3, axis=1), np.repeat(rate[:, None], 3, axis=1)


@pytest.mark.parametrize('zeta', [0.3, 0.5, 0.7])
def test_the_peak_gain_of_a_second_order_loop_is_its_closed_form(zeta):
    wn = 30.0
    loop = signal.lti([wn ** 2], [1.0, 2.0 * zeta * wn, wn ** 2])
    t, setpoints, rates = _stepped_log(loop, [0.0, 0.8, -0.5, 0.3])
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    np.testing.assert_allclose(step_peak_gain(t, setpoints, rates, HOLD),
                               (1.0 + overshoot) / (1.0 - overshoot), rtol=2e-3)


def test_a_loop_that_does_not_overshoot_has_a_peak_gain_of_one():
    t, setpoints, rates = _stepped_log(signal.lti([1.0], [0.03, 1.0]), [0.0, 0.6, -0.6])
    np.testing.assert_allclose(step_peak_gain(t, setpoints, rates, HOLD), 1.0, atol=1e-9)


def test_steps_too_small_to_read_are_left_out():
    loop = signal.lti([900.0], [1.0, 18.0, 900.0])  # zeta 0.3
    t, setpoints, rates = _stepped_log(loop, [0.0, 0.05])
    np.testing.assert_array_equal(step_peak_gain(t, setpoints, rates, HOLD), 1.0)
