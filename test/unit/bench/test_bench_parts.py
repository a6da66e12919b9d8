"""flmpc-bench parts: its clocks must not change what the step does, and must come off."""

from flmpc_ros.bench.parts import PIECES, time_pieces
from flmpc_ros.bench.replay import build
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import mpc
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()


@pytest.mark.parametrize('name', ['flmpc_exact', 'ampc'])
def test_timed_pieces_leave_the_step_unchanged(name):
    plant, states = QuadrotorPlant(QUAD), []
    reference = np.array([0.2, 0.8, 1.3])
    plain = build(name, SETTINGS, QUAD)
    torques = []
    for _ in range(25):
        states.append(plant.state.copy())
        torque, _ = plain.step(plant.state, reference)
        torques.append(torque)
        plant.step(torque, SETTINGS['ts'])
    kernels = (mpc.flmpc_qp_kernel, mpc.box_qp_kernel, mpc.step_outputs_kernel)
    timed = build(name, SETTINGS, QUAD)
    parts = time_pieces(timed, states, [reference] * len(states))
    assert (mpc.flmpc_qp_kernel, mpc.box_qp_kernel, mpc.step_outputs_kernel) == kernels
    assert '_prepare' not in vars(timed) and 'solve' not in vars(timed.qp)
    assert all(parts[piece] > 0 for piece in PIECES)
    # the timed replay went exactly as the plain run: the same memory at the end
    for attribute in ('plan', 'prev_input', 'prev_state'):
        np.testing.assert_array_equal(getattr(timed, attribute), getattr(plain, attribute))
    np.testing.assert_array_equal(timed.step(states[-1], reference)[0],
                                  plain.step(states[-1], reference)[0])
