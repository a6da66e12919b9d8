"""
Regression: case-2 trajectories match the snapshots stored in test/data (not a reference).

``test/data/flmpc_case2_before_optimization.npz`` is a snapshot, not a reference: it
records what the code did when it was made, right or wrong, so these tests catch an
unintended change of the answer (speed work, a refactor), not an error that was already
there. Correctness is checked elsewhere against independent references (scipy, Clarabel,
hand-derived laws: test_qp_reference.py, test_controllers.py, test_model.py).

The file is written by ``test/data/generate_flmpc_reference.py``, which pins each run's
controller, solver and solver tolerances and stores, per run, the commit and solver
version it was made with (``<run>_meta``):

- ``exact``, ``paper``: FLMPC with OSQP at eps 1e-6 (the only solver it had), made from
  the package as first committed, before any speed work; the code now must agree to
  1e-6 rad and 1e-6 N*m (OSQP stops at its tolerance, so not closer);
- ``flmpc_daqp`` (the default path: DAQP, exact constraints, M/N along the horizon),
  ``lmpc_daqp``, ``ampc_daqp``: made at a later commit; DAQP solves each QP exactly, so
  the runs must agree to 1e-9.
"""

import json
from pathlib import Path

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest

SNAPSHOT = Path(__file__).resolve().parents[2] / 'data' / 'flmpc_case2_before_optimization.npz'
REFERENCE = (0.2, 0.8, 1.3)
TOLERANCE = {'osqp': 1e-6, 'daqp': 1e-9}


def stored_run(run):
    """Return the stored states, torques and meta of one run."""
    with np.load(SNAPSHOT) as stored:
        return (stored[f'{run}_state'], stored[f'{run}_torque'],
                json.loads(str(stored[f'{run}_meta'])))


def rerun(name, overrides, steps, ts):
    """Run case 2 now with the pinned settings; return states and torques."""
    quad = load_quadrotor_params()
    settings = load_controller_settings(overrides={'controller_type': name, 'ts': ts,
                                                   **overrides})
    controller = make_controller(name, settings, quad)
    plant = QuadrotorPlant(quad)
    states, torques = [], []
    for _ in range(steps):
        torque, _ = controller.step(plant.state, REFERENCE)
        states.append(plant.state)
        torques.append(torque)
        plant.step(torque, ts)
    return np.array(states), np.array(torques)


@pytest.mark.parametrize('mode', ['exact', 'paper'])
def test_closed_loop_matches_pre_optimization_run(mode):
    """The 5 s case-2 FLMPC/OSQP loop agrees with the first commit's to 1e-6."""
    states, torques, meta = stored_run(mode)
    assert meta['solver'] == 'osqp'
    overrides = {'constraint_mode': mode, 'solver': 'osqp', 'osqp.eps_abs': 1e-6,
                 'osqp.eps_rel': 1e-6, 'osqp.max_iter': 4000, 'osqp.warm_start': True,
                 'osqp.polish': False}
    now_states, now_torques = rerun('flmpc', overrides, len(states), 0.01)
    assert np.max(np.abs(now_states - states)) < TOLERANCE['osqp']
    assert np.max(np.abs(now_torques - torques)) < TOLERANCE['osqp']


@pytest.mark.parametrize('run', ['flmpc_daqp', 'lmpc_daqp', 'ampc_daqp'])
def test_daqp_runs_match_their_snapshot(run):
    """The DAQP runs (FLMPC's default path, LMPC, AMPC) agree with their snapshot to 1e-9."""
    states, torques, meta = stored_run(run)
    assert meta['solver'] == 'daqp' and meta['steps'] == len(states)
    now_states, now_torques = rerun(meta['controller'], meta['settings'], meta['steps'],
                                    meta['ts'])
    assert np.max(np.abs(now_states - states)) < TOLERANCE['daqp']
    assert np.max(np.abs(now_torques - torques)) < TOLERANCE['daqp']
