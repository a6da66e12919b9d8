"""
flmpc-bench: per-step speed and closed-loop quality of every controller, in one run.

Usage: ``flmpc-bench [core] [--quick] [--no-peers] [--out DIR]``. The ``ros`` and
``soak`` modes belong to the nodes and the fault-injection work; ``parts`` splits one
MPC step into its pieces (``bench_parts``); ``envelope`` flies every controller from
random attitudes and spins (``bench_envelope``).

Speed is measured twice on the states of a closed-loop FLMPC run of each scenario
(``flmpc_ros.bench.replay``): each controller alone, then side by side in blocks of 25,
each controller taking a block in turn (round robin, the order rotating from block to
block), so that the machine's noise hits all of them alike while each runs with warm
caches, as it would in its own loop. Each controller keeps its own memory along the
replay. A row whose two medians differ by more than 2x is flagged; the table and the
ratios give the alone figures. Ratios, not absolute times, are the figures that carry
across machines. Floors, measured in the same replays:

- ``qp_floor``: the solver's own work on FLMPC's QP of each step, matrices built by
  the controller: its ``update`` (where a new A is factorised or transformed) and its
  ``solve`` (DAQP, the default; ``qp_floor_osqp`` for OSQP);
- ``unconstrained``: the unconstrained optimum -H^-1 q, one matrix-vector product.

Each controller's row also gives the median of its own solver time (``StepInfo.qp_time_s``).

Quality: each controller runs the scenario in closed loop; the accumulated cost
J = sum_k (z_k - z_d)' Q (z_k - z_d) + dU_k' R_U dU_k (FLMPC's Q on z, and its R on
dv mapped to the torque, R_U = R / I^2, the weights the NMPC peers optimise) is
computed on the true plant state, with the RMS tracking error and the violations.
"""

import argparse
import json
from pathlib import Path
import sys
import time

from flmpc_ros.bench.replay import (
    build, format_guard, PEERS, replay_timing, VARIANTS)
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.feedback import FeedbackLinearization
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np

SCENARIOS = ('case2', 'case2_mismatch')
TARGETS = (  # (ratio name, comparison, bound, what it means)
    ('dompc_over_flmpc', '>=', 50.0, 'do-mpc NMPC median step / FLMPC (exact) median step'),
    ('flmpc_over_qp_floor', '<=', 1.5, 'FLMPC median step / bare QP solve median'),
    ('flmpc_over_ampc', '<=', 0.25, 'FLMPC median step / AMPC median step'),
    ('cost_flmpc_over_dompc', '<=', 1.10, 'closed-loop J of FLMPC / do-mpc on case 2'),
    ('realtime_factor', '>=', 30.0, 'in-process case-2 closed loop: sim time / wall time'),
)


def build_parser():
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(prog='flmpc-bench', description=__doc__.split('\n')[1])
    parser.add_argument('mode', nargs='?', default='core', choices=('core', 'ros'),
                        help='core: controllers in-process; ros: the nodes over DDS '
                             '(flmpc-bench ros --help)')
    parser.add_argument('--quick', action='store_true',
                        help='a short run that only proves the bench works (CI)')
    parser.add_argument('--no-peers', action='store_true',
                        help='skip the do-mpc and CasADi NMPC peers')
    parser.add_argument('--out', default='out/bench', help='where bench.json goes')
    return parser


def main(argv=None) -> int:
    """Run the benchmark, print the table and write bench.json."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['ros']:
        from flmpc_ros.bench import ros as bench_ros
        return bench_ros.main(argv[1:])
    if argv[:1] == ['soak']:
        from flmpc_ros.bench import soak as bench_soak
        return bench_soak.main(argv[1:])
    if argv[:1] == ['parts']:
        from flmpc_ros.bench import parts as bench_parts
        return bench_parts.main(argv[1:])
    if argv[:1] == ['autopilot']:
        from flmpc_ros.bench import autopilot as bench_autopilot
        return bench_autopilot.main(argv[1:])
    if argv[:1] == ['envelope']:
        from flmpc_ros.bench import envelope as bench_envelope
        return bench_envelope.main(argv[1:])
    if argv[:1] == ['sitl']:
        from flmpc_ros.bench import sitl as bench_sitl
        return bench_sitl.main(argv[1:])
    args = build_parser().parse_args(argv)
    settings = load_controller_settings()
    quad = load_quadrotor_params()
    names = list(VARIANTS) + ([] if args.no_peers else list(PEERS))
    report = {'quick': args.quick, 'controllers': names, 'scenarios': {}}
    for scenario_name in SCENARIOS[:1] if args.quick else SCENARIOS:
        scenario = load_scenario(builtin_scenario_path(scenario_name))
        if args.quick:
            scenario = _shortened(scenario, 0.5)
        print(f'[bench] {scenario.name}: replay timing', file=sys.stderr, flush=True)
        timing = replay_timing(scenario, names, settings, quad)
        print(f'[bench] {scenario.name}: closed-loop quality', file=sys.stderr, flush=True)
        quality = closed_loop_quality(scenario, names, settings, quad)
        report['scenarios'][scenario.name] = {'timing_ms': timing, 'quality': quality}
    from flmpc_ros.sim.family import bench_family  # the mismatch family (docs/estimator.md)
    report['mismatch_family'] = bench_family(settings, quad, args.quick, not args.no_peers)
    report['realtime_factor'] = realtime_factor(settings, quad, args.quick)
    report['ratios'] = ratios(report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench.json').write_text(json.dumps(report, indent=2))
    print(format_report(report))
    return 0


def _shortened(scenario, duration_s):
    from dataclasses import replace
    return replace(scenario, duration_s=duration_s)


def closed_loop_quality(scenario, names, settings, quad):
    """Run each controller in closed loop; return J, RMS error and violations."""
    fl = FeedbackLinearization(quad, settings['fl_gains'])
    q_z, r_u = settings['flmpc.q'], settings['flmpc.r'] / quad.inertia ** 2
    quality = {}
    for name in names:
        trace = run_closed_loop(scenario, build(name, settings, quad), quad, settings['ts'])
        metrics = compute_metrics(trace, scenario, settings['torque_max'], settings['rate_max'])
        quality[name] = {
            'cost_J': accumulated_cost(trace, fl, q_z, r_u),
            'rms_error_rad': metrics['rms_error_rad'],
            'constraint_violations': metrics['constraint_violations'],
            'solver_failures': metrics['solver_failures'],
        }
    return quality


def accumulated_cost(trace, fl, q_z, r_u):
    """Return J over the control steps, on the true state (see the module docstring)."""
    steps_per_ts = (len(trace.t) - 1) // len(trace.t_control)
    true_states = trace.state[::steps_per_ts][:len(trace.t_control)]
    z = fl.to_z(true_states)
    reference = trace.reference_control
    error = z.copy()
    error[:, 0::2] -= reference
    error[:, 4] = (error[:, 4] + np.pi) % (2 * np.pi) - np.pi  # yaw the short way
    torque_steps = np.diff(np.vstack((np.zeros(3), trace.torque_command)), axis=0)
    return float(np.sum(error ** 2 * q_z) + np.sum(torque_steps ** 2 * r_u))


def realtime_factor(settings, quad, quick):
    """Return sim time / wall time of an in-process case-2 FLMPC run (1 kHz plant, 100 Hz)."""
    scenario = load_scenario(builtin_scenario_path(2))
    if quick:
        scenario = _shortened(scenario, 0.5)
    controller = build('flmpc_exact', settings, quad)
    start = time.perf_counter()
    run_closed_loop(scenario, controller, quad, settings['ts'])
    return scenario.duration_s / (time.perf_counter() - start)


def ratios(report):
    """Return the ratios the targets are stated in (from the first scenario, case 2)."""
    first = next(iter(report['scenarios'].values()))
    timing, quality = first['timing_ms'], first['quality']

    def median(name):
        return timing[name]['median'] if name in timing else None

    def divide(a, b):
        return None if a is None or b is None or b == 0 else a / b
    cost = {name: entry['cost_J'] for name, entry in quality.items()}
    return {
        'dompc_over_flmpc': divide(median('dompc'), median('flmpc_exact')),
        'casadi_over_flmpc': divide(median('casadi'), median('flmpc_exact')),
        'flmpc_over_qp_floor': divide(median('flmpc_exact'), median('qp_floor')),
        'flmpc_over_ampc': divide(median('flmpc_exact'), median('ampc')),
        'dompc_over_flmpc_osqp': divide(median('dompc'), median('flmpc_exact_osqp')),
        'flmpc_osqp_over_qp_floor_osqp': divide(median('flmpc_exact_osqp'),
                                                median('qp_floor_osqp')),
        'flmpc_osqp_over_ampc_osqp': divide(median('flmpc_exact_osqp'), median('ampc_osqp')),
        'cost_flmpc_over_dompc': divide(cost.get('flmpc_exact'), cost.get('dompc')),
        'realtime_factor': report['realtime_factor'],
    }


def format_report(report) -> str:
    """Format the timing and quality tables and the targets."""
    lines = []
    for scenario, entry in report['scenarios'].items():
        lines.append(f'{scenario}: per-step time (ms), replayed states, each controller alone')
        lines.append(f'  {"controller":<15} {"median":>8} {"p99":>8} {"max":>8} {"solver":>8}'
                     f'   {"J":>10} {"rms r/p/y (rad)":>22} {"viol":>5} {"fail":>5}')
        for name, stats in entry['timing_ms'].items():
            quality = entry['quality'].get(name)
            tail = ''
            if quality:
                rms = ' / '.join(f'{quality["rms_error_rad"][a]:.3f}'
                                 for a in ('roll', 'pitch', 'yaw'))
                tail = (f'   {quality["cost_J"]:>10.2f} {rms:>22} '
                        f'{quality["constraint_violations"]:>5} {quality["solver_failures"]:>5}')
            solver = stats.get('solver_median')
            solver = f'{solver:>8.4f}' if solver else f'{"-":>8}'  # 0: no QP (cascaded, peers)
            lines.append(f'  {name:<15} {stats["median"]:>8.4f} {stats["p99"]:>8.4f} '
                         f'{stats["max"]:>8.3f} {solver}{tail}')
        lines.extend(format_guard(entry['timing_ms']))
    lines.append('targets (ratios measured in this run):')
    for key, comparison, bound, meaning in TARGETS:
        value = report['ratios'].get(key)
        if value is None:
            verdict, text = 'not measured', '-'
        else:
            met = value >= bound if comparison == '>=' else value <= bound
            verdict, text = ('met' if met else 'MISSED'), f'{value:.3f}'
        lines.append(f'  {key:<24} {text:>9} {comparison} {bound:<6} {verdict:<12} {meaning}')
    notes = {'casadi_over_flmpc': 'direct CasADi NMPC median step / FLMPC'}
    for key in ('casadi_over_flmpc', 'dompc_over_flmpc_osqp', 'flmpc_osqp_over_qp_floor_osqp',
                'flmpc_osqp_over_ampc_osqp'):
        value = report['ratios'].get(key)
        if value is not None:
            lines.append(f'  {key:<30} {value:>9.3f}  '
                         f'({notes.get(key, "the same ratio with OSQP for both")})')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
