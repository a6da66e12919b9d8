"""
Write the stored case-2 FLMPC trajectories used by test_optimization_accuracy.py.

Usage: ``python generate_flmpc_reference.py <package source dir> <out.npz>``. The stored
file was made from the first commit of the package, before any speed work.
"""

import sys

import numpy as np


def main(source_dir: str, out_path: str):
    """Run case 2 (exact and paper modes) for 5 s and save states and torques."""
    sys.path.insert(0, source_dir)
    from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
    from flmpc_ros.core.controllers import make_controller
    from flmpc_ros.core.model import QuadrotorPlant
    quad = load_quadrotor_params()
    out = {}
    for mode in ('exact', 'paper'):
        settings = load_controller_settings(overrides={'constraint_mode': mode})
        controller = make_controller('flmpc', settings, quad)
        plant = QuadrotorPlant(quad)
        states, torques = [], []
        for _ in range(500):
            torque, _ = controller.step(plant.state, [0.2, 0.8, 1.3])
            states.append(plant.state)
            torques.append(torque)
            plant.step(torque, 0.01)
        out[mode + '_state'] = np.array(states)
        out[mode + '_torque'] = np.array(torques)
    np.savez_compressed(out_path, **out)


if __name__ == '__main__':
    main(sys.argv[1], sys.argv[2])
