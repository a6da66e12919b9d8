"""
Speed work must not change the answer: case-2 trajectories match the stored pre-optimization run.

``test/data/flmpc_case2_before_optimization.npz`` was produced by
``test/data/generate_flmpc_reference.py`` from the package as first committed (the
straightforward implementation, before any speed work), at the shipped solver
tolerances, with OSQP (the only solver it had). The optimized controller, run the same
way now with OSQP, must agree to 1e-6 rad.
"""

from pathlib import Path

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest

REFERENCE = Path(__file__).resolve().parents[2] / 'data' / 'flmpc_case2_before_optimization.npz'


@pytest.mark.parametrize('mode', ['exact', 'paper'])
def test_closed_loop_matches_pre_optimization_run(mode):
    """The 5 s case-2 closed loop agrees with the stored run to 1e-6 rad and 1e-6 N*m."""
    stored = np.load(REFERENCE)
    quad = load_quadrotor_params()
    settings = load_controller_settings(overrides={'constraint_mode': mode, 'solver': 'osqp'})
    controller = make_controller('flmpc', settings, quad)
    plant = QuadrotorPlant(quad)
    states, torques = [], []
    for _ in range(len(stored[f'{mode}_state'])):
        torque, _ = controller.step(plant.state, [0.2, 0.8, 1.3])
        states.append(plant.state)
        torques.append(torque)
        plant.step(torque, 0.01)
    assert np.max(np.abs(np.array(states) - stored[f'{mode}_state'])) < 1e-6
    assert np.max(np.abs(np.array(torques) - stored[f'{mode}_torque'])) < 1e-6
