"""
Delay compensation: predicting the measured state to when the torque acts.

The reference is an explicit simulation of a loop whose torque takes effect one
control period after the state it was computed from.
"""

from flmpc_ros.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.controllers import make_controller
from flmpc_ros.model import predict_state, QuadrotorPlant
import numpy as np
import pytest

QUAD = load_quadrotor_params()
CASE2 = [0.2, 0.8, 1.3]


def test_predict_state_is_the_plant_stepped_over_the_horizon():
    """predict_state equals an explicit plant run with the torque held; 0 s is a copy."""
    x = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2])
    torque = np.array([0.05, -0.02, 0.01])
    plant = QuadrotorPlant(QUAD, x)
    for _ in range(7):
        plant.step(torque, 0.001)
    np.testing.assert_allclose(predict_state(QUAD, x, torque, 0.007), plant.state, atol=1e-12)
    np.testing.assert_array_equal(predict_state(QUAD, x, torque, 0.0), x)


def delayed_loop(compensate: bool, delay_steps: int = 10, sub_dt: float = 0.001):
    """Case 2 where each torque acts ``delay_steps`` ms after its state was measured."""
    controller = make_controller('flmpc', load_controller_settings(), QUAD)
    plant = QuadrotorPlant(QUAD)
    acting = np.zeros(3)
    for _ in range(500):
        x = plant.state
        if compensate:
            x = predict_state(QUAD, x, acting, delay_steps * sub_dt)
        torque, _ = controller.step(x, CASE2)
        for j in range(10):
            if j == delay_steps:
                acting = torque
            plant.step(acting, sub_dt)
        if delay_steps >= 10:
            acting = torque
    return plant.state


@pytest.mark.parametrize('compensate', [False, True])
def test_one_period_delay_needs_compensation(compensate):
    """With a full-period delay FLMPC diverges unless the state is predicted over it."""
    final = delayed_loop(compensate)
    error = np.max(np.abs(final[:3] - CASE2))
    if compensate:
        assert error < 0.01
    else:
        assert error > 1.0
