"""
The benchmarked controllers, the states they are timed on, and how they are timed.

``VARIANTS`` are the package's controllers with the settings each row of
``flmpc-bench`` uses; ``PEERS`` the NMPC peers (``flmpc_ros.bench.peers``). Every mode
of the bench (``cli``, ``parts``, ``bounds``) builds them here and replays the states
of one closed-loop FLMPC run (``recorded_states``), so that each is timed on the same
inputs.

``replay_timing`` times every controller twice on those states: *alone* (a fresh
controller stepping all of them, nothing else running in the process between its
steps) and in the *round robin* (blocks of ``REPLAY_BLOCK`` states, each controller
in turn, the order rotating from block to block). A row whose two medians differ by
more than ``SPREAD_LIMIT`` was disturbed by something the bench did not control; its
alone figure is the clean one, and the one the ratios use (docs/performance.md,
"How the bench guards its figures").
"""

import os
import time

from flmpc_ros.bench.stats import percentiles
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np

VARIANTS = {  # name: (controller type, setting overrides); the default solver is DAQP
    'flmpc_exact': ('flmpc', {'constraint_mode': 'exact'}),
    'flmpc_paper': ('flmpc', {'constraint_mode': 'paper'}),
    'flmpc_held': ('flmpc', {'constraint_mode': 'exact', 'mn_along_horizon': False}),
    'flmpc_exact_osqp': ('flmpc', {'constraint_mode': 'exact', 'solver': 'osqp'}),
    'flmpc_paper_osqp': ('flmpc', {'constraint_mode': 'paper', 'solver': 'osqp'}),
    'lmpc': ('lmpc', {}),
    'ampc': ('ampc', {}),
    'ampc_osqp': ('ampc', {'solver': 'osqp'}),
    'cascaded': ('cascaded', {}),
}
PEERS = ('dompc', 'casadi')
REPLAY_BLOCK = 25  # states each controller takes in a row in the round robin
SPREAD_LIMIT = 2.0  # round-robin median / alone median (either way) that flags a row
# the rows timed inside flmpc_exact's and flmpc_exact_osqp's steps
FLOORS = {'qp_floor': 'flmpc_exact', 'unconstrained': 'flmpc_exact',
          'qp_floor_osqp': 'flmpc_exact_osqp'}


def build(name, settings, quad):
    """Build a benchmarked controller: a package variant or an NMPC peer."""
    if name in PEERS:
        from flmpc_ros.bench.peers import make_peer
        return make_peer(name, settings, quad)
    kind, overrides = VARIANTS[name]
    return make_controller(kind, settings.updated({'controller_type': kind, **overrides}), quad)


def recorded_states(scenario, settings, quad):
    """Return the (state, reference) pairs a closed-loop FLMPC run sees at each Ts."""
    trace = run_closed_loop(scenario, build('flmpc_exact', settings, quad), quad, settings['ts'])
    return trace.measured, trace.reference_control


def replay_timing(scenario, names, settings, quad):
    """
    Time every controller alone and in the round robin on the same states; return stats.

    Per row (ms): the alone figures (median, p99, max, mean, samples, solver_median),
    ``round_robin`` (the same figures in the round robin), ``spread`` (round-robin
    median / alone median) and ``flagged`` (the two medians differ by more than
    ``SPREAD_LIMIT``).
    """
    states, references = recorded_states(scenario, settings, quad)
    pairs = list(zip(states, references))
    alone = {}
    for name in names:  # each from a fresh build, so the two passes start alike
        alone.update(_replay([name], settings, quad, pairs, len(pairs)))
    together = _replay(names, settings, quad, pairs, REPLAY_BLOCK)
    stats = {}
    for name, (seconds, solver) in alone.items():
        stats[name] = _stats(seconds, solver)
        stats[name]['round_robin'] = _stats(*together[name])
        rr_median = stats[name]['round_robin']['median']
        spread = rr_median / stats[name]['median'] if stats[name]['median'] > 0 else None
        stats[name]['spread'] = spread
        stats[name]['flagged'] = spread is not None and not (
            1.0 / SPREAD_LIMIT <= spread <= SPREAD_LIMIT)
    return stats


def _replay(names, settings, quad, pairs, block):
    """Step fresh controllers over ``pairs`` in blocks, in turn; return times per row (s)."""
    controllers = {name: build(name, settings, quad) for name in names}
    times = {name: ([], []) for name in names}  # (wall time of step, its solver time)
    flmpc = controllers.get('flmpc_exact')
    if flmpc is not None:
        inverse_hessian = -np.linalg.inv(flmpc.hessian[:flmpc.n_dv, :flmpc.n_dv])
    for row, owner in FLOORS.items():
        if owner in controllers:
            times[row] = ([], None)
    order = list(controllers.items())
    for index, first in enumerate(range(0, len(pairs), block)):
        # every controller takes the same block of states in turn, its caches warm as in
        # a real loop; the turn order rotates so that machine noise is shared out evenly
        shift = index % len(order)
        for name, controller in order[shift:] + order[:shift]:
            wall, solver = times[name]
            for state, reference in pairs[first:first + block]:
                start = time.perf_counter()
                _, info = controller.step(state, reference)
                wall.append(time.perf_counter() - start)
                solver.append(info.qp_time_s)
                if name == 'flmpc_exact':
                    times['qp_floor'][0].append(info.qp_time_s)
                    times['unconstrained'][0].append(_time_unconstrained(inverse_hessian, flmpc))
                elif name == 'flmpc_exact_osqp':
                    times['qp_floor_osqp'][0].append(info.qp_time_s)
    return times


def _time_unconstrained(inverse_hessian, controller):
    q = controller.q_vector[:controller.n_dv]
    start = time.perf_counter()
    inverse_hessian @ q
    return time.perf_counter() - start


def _stats(seconds, solver=None):
    ms = np.asarray(seconds) * 1e3
    figures = percentiles(ms)
    stats = {'median': figures['p50'], 'p99': figures['p99'], 'max': figures['max'],
             'mean': float(np.mean(ms)), 'samples': int(ms.size)}
    if solver is not None:
        stats['solver_median'] = float(np.median(solver)) * 1e3
    return stats


def format_guard(timing) -> list:
    """Return the lines of the alone vs round-robin check, one per row of ``timing``."""
    lines = [f'  timing guard: median alone vs in the round robin (ms), a row flagged when '
             f'they differ by more than {SPREAD_LIMIT:g}x; the ratios use the alone figures; '
             f'OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS", "unset")}']
    for name, stats in timing.items():
        spread = stats.get('spread')
        if spread is None:
            continue
        verdict = 'FLAGGED' if stats['flagged'] else 'ok'
        lines.append(f'  {name:<15} alone {stats["median"]:>8.4f}  round robin '
                     f'{stats["round_robin"]["median"]:>8.4f}  x{spread:>6.2f}  {verdict}')
    flagged = [name for name, stats in timing.items() if stats.get('flagged')]
    lines.append(f'  timing guard: {len(flagged)} row(s) flagged'
                 + (f': {", ".join(flagged)}' if flagged else ''))
    return lines
