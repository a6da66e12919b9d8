"""
Write the stored case-2 trajectories used by test_optimization_accuracy.py (a snapshot).

Usage::

    python generate_flmpc_reference.py <package source dir> <out.npz> [--keep OLD.npz]
                                       [--runs NAME ...] [--commit TEXT]

Each run of ``RUNS`` is case 2 (the reference 0.2, 0.8, 1.3 rad from hover, on the
nonlinear plant, Ts = 0.01 s) for a fixed number of steps, with its controller, solver
and solver tolerances pinned here, not taken from the shipped YAML, so that a change of
a default does not silently change what the file means. For each run the file holds
``<run>_state`` and ``<run>_torque`` and ``<run>_meta``: a JSON text with the commit of
the source dir, the solver and its version, and the settings the run pinned.

``--keep OLD.npz`` copies every run of OLD that is not regenerated (with its meta): the
OSQP runs ``exact`` and ``paper`` were made from the package as first committed, before
any speed work, and are kept as they were; ``--runs`` regenerates only the runs named.
"""

import argparse
import importlib.metadata
import json
import subprocess
import sys

import numpy as np

REFERENCE = (0.2, 0.8, 1.3)
TS = 0.01
OSQP_PINNED = {'solver': 'osqp', 'osqp.eps_abs': 1e-6, 'osqp.eps_rel': 1e-6,
               'osqp.max_iter': 4000, 'osqp.warm_start': True, 'osqp.polish': False}
DAQP_PINNED = {'solver': 'daqp', 'daqp.iter_limit': 1000}
# run name -> (controller, pinned settings, steps)
RUNS = {
    'exact': ('flmpc', {**OSQP_PINNED, 'constraint_mode': 'exact'}, 500),
    'paper': ('flmpc', {**OSQP_PINNED, 'constraint_mode': 'paper'}, 500),
    'flmpc_daqp': ('flmpc', {**DAQP_PINNED, 'constraint_mode': 'exact',
                             'mn_along_horizon': True}, 300),
    'lmpc_daqp': ('lmpc', dict(DAQP_PINNED), 300),
    'ampc_daqp': ('ampc', dict(DAQP_PINNED), 300),
}
# what the kept first-commit runs were made with (the generator then recorded nothing)
FIRST_COMMIT_META = {'commit': '8342f0b2a2949f3e71373b21b82bb0f4979f899e',
                     'solver': 'osqp', 'solver_version': 'not recorded',
                     'note': 'package as first committed, shipped OSQP tolerances'}


def commit_of(source_dir: str) -> str:
    """Return the git commit of the source dir (with '-dirty' if it has changes)."""
    def git(*args):
        return subprocess.run(['git', '-C', source_dir, *args], capture_output=True,
                              text=True, check=True).stdout.strip()
    try:
        return git('rev-parse', 'HEAD') + ('-dirty' if git('status', '--porcelain') else '')
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def run_case2(name: str, overrides: dict, steps: int):
    """Return the (steps, 6) plant states and (steps, 3) torques of one run."""
    from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
    from flmpc_ros.core.controllers import make_controller
    from flmpc_ros.core.model import QuadrotorPlant
    quad = load_quadrotor_params()
    settings = load_controller_settings(overrides={'controller_type': name, 'ts': TS,
                                                   **overrides})
    controller = make_controller(name, settings, quad)
    plant = QuadrotorPlant(quad)
    states, torques = [], []
    for _ in range(steps):
        torque, _ = controller.step(plant.state, REFERENCE)
        states.append(plant.state)
        torques.append(torque)
        plant.step(torque, TS)
    return np.array(states), np.array(torques)


def main(argv=None):
    """Generate the runs asked for, keep the others from --keep, and save the file."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('source_dir')
    parser.add_argument('out')
    parser.add_argument('--keep', help='copy the runs not regenerated from this file')
    parser.add_argument('--runs', nargs='+', choices=sorted(RUNS), default=sorted(RUNS))
    parser.add_argument('--commit', help='the commit to record (default: git of source_dir)')
    args = parser.parse_args(argv)
    sys.path.insert(0, args.source_dir)
    out = {}
    if args.keep:
        with np.load(args.keep) as old:
            for key in old.files:
                run = key.rsplit('_', 1)[0]
                if run not in args.runs:
                    out[key] = old[key]
            for run in {key.rsplit('_', 1)[0] for key in old.files} - set(args.runs):
                out.setdefault(f'{run}_meta', np.array(json.dumps(FIRST_COMMIT_META)))
    commit = args.commit or commit_of(args.source_dir)
    for run in args.runs:
        name, overrides, steps = RUNS[run]
        out[f'{run}_state'], out[f'{run}_torque'] = run_case2(name, overrides, steps)
        meta = {'commit': commit, 'controller': name, 'steps': steps, 'ts': TS,
                'reference': REFERENCE, 'solver': overrides['solver'],
                'solver_version': importlib.metadata.version(overrides['solver']),
                'settings': overrides}
        out[f'{run}_meta'] = np.array(json.dumps(meta))
    np.savez_compressed(args.out, **out)


if __name__ == '__main__':
    main()
