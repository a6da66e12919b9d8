"""
Delay compensation: predicting the measured state to when the torque acts.

The references are scipy's solve_ivp for the prediction itself, and an explicit
simulation of a loop whose torque takes effect one control period after the state it
was computed from.
"""

from flmpc_ros.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.controllers import make_controller
from flmpc_ros.model import attitude_dynamics, predict_state, QuadrotorPlant
import numpy as np
import pytest
from scipy.integrate import solve_ivp

QUAD = load_quadrotor_params()
CASE2 = [0.2, 0.8, 1.3]


@pytest.mark.parametrize('horizon_s', [0.0005, 0.007, 0.012, 0.03, 0.51])
def test_predict_state_solves_the_model_over_the_horizon(horizon_s):
    """predict_state equals solve_ivp of eq. 5 with the torque held, to 1e-10."""
    x = np.array([0.1, -0.2, 0.3, 1.5, -1.4, 1.2])
    torque = np.array([0.05, -0.02, 0.01])
    exact = solve_ivp(lambda _, s: attitude_dynamics(s, torque, QUAD.inertia, np.sin, np.cos),
                      (0.0, horizon_s), x,
                      method='DOP853', rtol=1e-13, atol=1e-14).y[:, -1]
    np.testing.assert_allclose(predict_state(QUAD, x, torque, horizon_s), exact, atol=1e-10)


def test_predict_state_over_zero_is_a_copy():
    x = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2])
    predicted = predict_state(QUAD, x, np.zeros(3), 0.0)
    np.testing.assert_array_equal(predicted, x)
    assert predicted is not x


def delayed_loop(compensate: bool, delay_steps: int = 10, sub_dt: float = 0.001):
    """
    Case 2 where each torque acts ``delay_steps`` ms after its state was measured.

    Return the final state, the controller's failed QPs and the largest body rate seen.
    """
    controller = make_controller('flmpc', load_controller_settings(), QUAD)
    plant = QuadrotorPlant(QUAD)
    acting, fastest = np.zeros(3), 0.0
    for _ in range(500):
        x = plant.state
        if compensate:
            x = predict_state(QUAD, x, acting, delay_steps * sub_dt)
        torque, _ = controller.step(x, CASE2)
        for j in range(10):
            if j == delay_steps:
                acting = torque
            plant.step(acting, sub_dt)
            fastest = max(fastest, np.max(np.abs(plant.state[3:])))
        if delay_steps >= 10:
            acting = torque
    return plant.state, controller.failures, fastest


@pytest.mark.parametrize('compensate', [False, True])
def test_one_period_delay_needs_compensation(compensate):
    """
    With a full-period delay FLMPC overshoots its rate bounds unless the state is predicted.

    Uncompensated, the rates pass the 1.5 rad/s bound by more than half and the hard QP
    is infeasible on many steps; the soft-bound fallback brings the loop back (before it
    existed, this loop diverged). Predicted over the delay, the bounds hold.
    """
    final, failures, fastest = delayed_loop(compensate)
    assert np.max(np.abs(final[:3] - CASE2)) < 0.01
    if compensate:
        assert failures == 0 and fastest < 1.5 * 1.01
    else:
        assert failures > 10 and fastest > 1.5 * 1.5
