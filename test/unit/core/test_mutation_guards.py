"""
Behaviours a mutation check found unguarded (docs/mutation.md): each test fails on its mutant.

- the solver-failure fallback is the shifted plan, computed here from the previous plan and
  input (the torque-space move for LMPC and AMPC; for FLMPC the virtual input mapped through
  an independent feedback linearization), never a zero or held torque;
- after the clock goes back (a simulation reset, a clock jump) RateFLMPC's delay
  compensation no longer replays the commands of before: the compensated state is scipy's
  solve_ivp of the lag plant with the measured rates held, as with no command history;
- ``predict_state_through`` refuses a state or a torque of the wrong size or with a
  non-finite entry, by name.
"""

import math

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers.autopilot import RateFLMPC
from flmpc_ros.core.controllers.mpc import AMPC, FLMPC, LMPC
from flmpc_ros.core.delay import predict_state_through
from flmpc_ros.core.feedback import FeedbackLinearization
from flmpc_ros.core.model import attitude_dynamics, QuadrotorPlant
import numpy as np
import pytest
from scipy.integrate import solve_ivp

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()
TS = SETTINGS['ts']
CLASSES = {'flmpc': FLMPC, 'lmpc': LMPC, 'ampc': AMPC}


def build(name, **overrides):
    """Build the controller class itself (no start-up supervisor around it)."""
    return CLASSES[name](SETTINGS.replace(controller_type=name, **overrides), QUAD)


# ----- the fallback: the shifted plan -------------------------------------------------------

@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc'])
def test_a_failed_solve_applies_the_previous_plan_shifted_by_one_step(name):
    """
    Both QPs fail (iteration limit 1): the torque is the previous plan's next move.

    The hard-bound QP fails, then its soft-bound twin: the twin's own fallback applies.

    Ten solved steps towards a small attitude (no bound active) leave a plan of moves
    dU (or dv for FLMPC) over Nc steps; the failing step applies its second move to the
    last input: U_k = U_k-1 + dU_2, or U_k = I M(z_k)^-1 (v_k-1 + dv_2 - N(z_k)).
    """
    controller = build(name)
    plant = QuadrotorPlant(QUAD, [0.02, -0.01, 0.0, 0.1, -0.1, 0.05])
    reference = [0.05, -0.04, 0.03]
    for _ in range(10):
        torque, info = controller.step(plant.state, reference)
        assert not info.fallback_used
        plant.step(torque, TS)
    previous_plan, previous_input = controller.plan.copy(), controller.prev_input.copy()
    for qp_owner in (controller, controller.relaxed):
        qp_owner.qp.iteration_limit = 1
    state = plant.state
    # a large step of the reference: the QP's bounds become active, one iteration is short
    torque, info = controller.step(state, [0.9, -0.9, 0.9])
    assert info.fallback_used and info.status.count('daqp exit') == 2, info.status
    if name == 'flmpc':
        fl = FeedbackLinearization(QUAD, SETTINGS['fl_gains'])
        expected = fl.torque(fl.to_z(state), previous_input + previous_plan[3:6])
    else:
        expected = previous_input + previous_plan[3:6]
    assert np.all(np.abs(expected) < controller.torque_max)  # nothing clipped
    assert np.linalg.norm(expected - torque_held(previous_input, name, state)) > 1e-6
    np.testing.assert_allclose(torque, expected, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(torque) > 1e-4  # a zero torque is not the fallback


def torque_held(previous_input, name, state):
    """Return the torque of the last input held (the plan's move dropped)."""
    if name != 'flmpc':
        return previous_input
    fl = FeedbackLinearization(QUAD, SETTINGS['fl_gains'])
    return fl.torque(fl.to_z(state), previous_input)


# ----- RateFLMPC: the clock going back drops the command history ----------------------------

def lag_plant_with_rates_held(x0, horizon_s, tau_s):
    """Return solve_ivp of Phi_dot = W omega, omega_dot = (omega_0 - omega) / tau."""
    held = np.array(x0[3:6], dtype=float)

    def derivative(_, s):
        euler = attitude_dynamics(s, np.zeros(3), QUAD.inertia, np.sin, np.cos)[:3]
        return np.concatenate((euler, (held - s[3:6]) / tau_s))
    return solve_ivp(derivative, (0.0, horizon_s), np.asarray(x0, dtype=float),
                     method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]


def test_after_the_clock_goes_back_no_command_of_before_is_replayed():
    """
    Commands sent at 10.00-10.04 s, then the clock reads 10.01 s: none of them applies.

    With a 40 ms link delay, the compensation window from 10.01 s would hold the commands
    of 10.00 and 10.01 s were they kept. Dropped, the state is predicted with the measured
    rates held (the command in effect unknown), as for a controller that sent nothing.
    """
    delay = 0.04
    tau_s = float(np.max(SETTINGS['rate_loop_tau_s']))  # the shipped first-order rate loop
    assert tau_s > 0.0 and np.all(np.asarray(SETTINGS['rate_loop_tau_s']) == tau_s)
    assert not np.any(SETTINGS['rate_loop_tau2_s'])
    controller = RateFLMPC(SETTINGS, QUAD)
    x = np.array([0.1, -0.2, 0.3, 0.0, 0.0, 0.0])
    for k in range(5):
        controller.set_timing(0.0, delay, now_s=10.0 + k * TS)
        _, info = controller.step(x, [-0.25, -0.2, 0.5])
        assert np.linalg.norm(info.predicted_rates) > 0.1  # commands worth replaying
    measured = np.array([0.11, -0.21, 0.31, -0.4, -0.3, 0.5])
    controller.set_timing(0.0, delay, now_s=10.0 + TS)
    controller.step(measured, [-0.25, -0.2, 0.5])
    exact = lag_plant_with_rates_held(measured, delay, tau_s)
    np.testing.assert_allclose(controller.trajectory[0][0::2], exact[0:3], atol=1e-7)
    np.testing.assert_allclose(controller.linearization[4][0], exact[3:6], atol=1e-7)
    report = controller.timing_report()
    assert report['commands_in_window'] == 0 and report['clock_faults'] == 1


# ----- predict_state_through's input checks -------------------------------------------------

GOOD_STATE = [0.1, -0.2, 0.3, 0.5, -0.4, 0.2]


@pytest.mark.parametrize('state', [
    GOOD_STATE[:5], GOOD_STATE + [0.0], [math.nan] + GOOD_STATE[1:],
    GOOD_STATE[:3] + [math.inf, 0.0, 0.0], GOOD_STATE[:5] + [-math.inf]])
def test_a_wrong_or_non_finite_state_is_refused(state):
    with pytest.raises(ValueError, match='state must be 6 finite numbers'):
        predict_state_through(QUAD, state, [(0.0, [0.01, 0.0, 0.0])], 0.01)


@pytest.mark.parametrize('torque', [
    [0.01, 0.0], [0.01, 0.0, 0.0, 0.0], [math.nan, 0.0, 0.0], [0.0, math.inf, 0.0],
    [0.0, 0.0, -math.inf]])
@pytest.mark.parametrize('position', [0, 1])
def test_a_wrong_or_non_finite_torque_in_effect_is_refused(torque, position):
    """The first torque of the schedule, or a later one that acts within the horizon."""
    schedule = [(0.0, [0.01, 0.0, 0.0]), (0.004, [0.0, 0.01, 0.0])]
    schedule[position] = (schedule[position][0], torque)
    with pytest.raises(ValueError, match='torque must be 3 finite numbers'):
        predict_state_through(QUAD, GOOD_STATE, schedule, 0.01)


def test_good_inputs_at_the_sizes_are_accepted():
    """The checks refuse nothing good: 6 and 3 finite numbers, as lists or arrays."""
    predicted = predict_state_through(QUAD, np.array(GOOD_STATE),
                                      [(0.0, np.array([0.01, 0.0, 0.0]))], 0.01)
    assert predicted.shape == (6,) and np.all(np.isfinite(predicted))
