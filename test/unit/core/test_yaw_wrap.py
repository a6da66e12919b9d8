"""
A yaw crossing +-pi: the measurement wraps, the controllers must not notice.

The plant's yaw is continuous; a quaternion-based estimate gives it in (-pi, pi]. Each
controller is run twice on the nonlinear plant from yaw 3.0 to a yaw reference 0.28 rad
the short way round, across +pi: once fed the wrapped yaw and the reference -3.0 as a
ROS node would give them, once fed the plant's continuous yaw and the reference
2 pi - 3.0. The two runs must be the same run (to 1e-9), and the turn must stay a
small one: the yaw torque and yaw rate stay within what a 0.28 rad step needs.
"""

import math

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest

QUAD = load_quadrotor_params()
START_YAW, WRAPPED_REFERENCE = 3.0, -3.0
CONTINUOUS_REFERENCE = WRAPPED_REFERENCE + 2.0 * math.pi  # 0.28 rad beyond the start
STEPS = 300  # 3 s at Ts = 0.01
# a 0.28 rad yaw step: torque_max is 1 N*m and the rate bound 1.5 rad/s; turning the long
# way (-6 rad) or a 2 pi jump seen as an error saturates both
MAX_YAW_TORQUE = 0.3  # N*m
MAX_YAW_RATE = 0.75  # rad/s


def wrap(angle):
    """Return the angle in (-pi, pi], as an attitude estimate from a quaternion gives it."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


def closed_loop(name, wrapped):
    """Run one controller; return the (steps, 3) torques and (steps + 1, 6) plant states."""
    settings = load_controller_settings(overrides={'controller_type': name})
    controller = make_controller(name, settings, QUAD)
    plant = QuadrotorPlant(QUAD, [0.0, 0.0, START_YAW, 0.0, 0.0, 0.0])
    reference = [0.0, 0.0, WRAPPED_REFERENCE if wrapped else CONTINUOUS_REFERENCE]
    torques, states = [], [plant.state]
    for _ in range(STEPS):
        measured = plant.state
        if wrapped:
            measured[2] = wrap(measured[2])
        torque, _ = controller.step(measured, reference)
        plant.step(torque, settings['ts'])
        torques.append(torque)
        states.append(plant.state)
    return np.array(torques), np.array(states)


@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc', 'cascaded'])
def test_a_run_across_pi_is_the_run_with_continuous_yaw(name):
    torques_wrapped, states_wrapped = closed_loop(name, wrapped=True)
    torques, states = closed_loop(name, wrapped=False)
    assert np.max(states[:, 2]) > math.pi + 0.1  # the run does cross +pi
    np.testing.assert_allclose(torques_wrapped, torques, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(states_wrapped, states, rtol=0.0, atol=1e-9)
    assert np.max(np.abs(torques_wrapped[:, 2])) <= MAX_YAW_TORQUE
    assert np.max(np.abs(states_wrapped[:, 5])) <= MAX_YAW_RATE
    assert abs(states_wrapped[-1, 2] - CONTINUOUS_REFERENCE) < 0.02  # and it gets there
