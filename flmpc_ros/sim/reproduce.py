"""
flmpc-reproduce: run the paper's cases for every controller and write the results.

Usage: ``flmpc-reproduce [--case N ...] [--scenario FILE ...] [--controllers NAME ...]
[--config FILE] [--quadrotor FILE] [--out DIR] [--no-plots] [--bag]``
(also ``python -m flmpc_ros.sim.reproduce``). Without --case or --scenario it runs the
shipped cases 1, 2 and 3.

Writes to --out (default ``out/reproduce``): ``metrics.json``
(``{scenario: {controller: metrics}}``, see ``flmpc_ros.sim.metrics``), ``table2.md``
(case 2 beside the paper's Table 2), one CSV trace per run at plant rate
(``<scenario>_<controller>.csv``) and one figure per scenario (``<scenario>.png``).
Progress goes to stderr, a summary table to stdout. ``--family [FILE]`` runs the
model-mismatch family instead (``flmpc_ros.sim.family``; --controllers then names its rows).

Exit codes: 0 all runs done; 1 a run failed (the others are still written);
2 bad input (unknown controller, malformed scenario or parameter file), nothing run.
"""

import argparse
import json
from pathlib import Path
import platform
import sys
import time

from flmpc_ros.core.config import (
    load_controller_settings, load_quadrotor_params, TORQUE_CONTROLLER_NAMES)
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import plant_steps_per_control_step, run_closed_loop
import numpy as np

DEFAULT_CASES = (1, 2, 3)
TABLE2_SCENARIO = 'case2'
# Paper Table 2 (case 2) as published: response time (s) and overshoot (%) for
# roll/pitch/yaw, mean computation time (ms) in MATLAB quadprog on an i5-9400F.
PAPER_TABLE2 = {
    'flmpc': ((0.83, 0.95, 2.07), (0.46, 0.00, 0.01), 6.03),
    'lmpc': ((0.76, 2.7, 2.25), (1.07, 2.17, 1.88), 5.23),
    'ampc': ((0.63, 1.65, 1.90), (1.67, 0.00, 0.00), 47.59),
}
CSV_COLUMNS = ('t', 'phi_ref', 'theta_ref', 'psi_ref', 'phi', 'theta', 'psi', 'p', 'q', 'r',
               'U1', 'U2', 'U3', 'D1', 'D2', 'D3')


class InputError(Exception):
    """A problem with what the user asked for; reported without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='flmpc-reproduce',
        description='Run the paper cases (or any scenario) for each controller; write '
                    'metrics.json, table2.md, CSV traces and figures.')
    parser.add_argument('--case', type=int, action='append', metavar='N',
                        help='shipped case number (repeatable; default 1 2 3 unless '
                             '--scenario is given)')
    parser.add_argument('--scenario', action='append', metavar='FILE',
                        help='scenario YAML file (repeatable)')
    parser.add_argument('--controllers', nargs='+', metavar='NAME',
                        help='controllers to run (default: the list in the scenario); '
                             f'any of {", ".join(TORQUE_CONTROLLER_NAMES)}')
    parser.add_argument('--config', metavar='FILE',
                        help='controller parameter file (ROS 2 format), over config/flmpc.yaml')
    parser.add_argument('--quadrotor', metavar='FILE',
                        help='quadrotor parameter file, over config/quadrotor.yaml')
    parser.add_argument('--out', default='out/reproduce', metavar='DIR',
                        help='output directory (default: out/reproduce)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    parser.add_argument('--family', nargs='?', const='', metavar='FILE',
                        help='run the model-mismatch family instead (default '
                             'config/scenarios/mismatch_family.yaml): DIR/family.md, '
                             '.json, .png (flmpc_ros.sim.family)')
    parser.add_argument('--bag', action='store_true',
                        help='also write each run as a rosbag2 bag: '
                             'DIR/bag/<scenario>_<controller>')
    return parser


def main(argv=None) -> int:
    """Run flmpc-reproduce; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:       # --help (0) or a usage error (2)
        return int(done.code or 0)
    if args.family is not None:  # the model-mismatch family (docs/estimator.md)
        from flmpc_ros.sim.family import main_family
        try:
            settings = load_controller_settings(args.config)
            return main_family(args, settings, load_quadrotor_params(args.quadrotor))
        except (InputError, ValueError, FileNotFoundError) as error:
            print(f'flmpc-reproduce: error: {error}', file=sys.stderr)
            return 2
    try:
        settings, quad, plan = prepare(args)
    except (InputError, ValueError, FileNotFoundError) as error:
        print(f'flmpc-reproduce: error: {error}', file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, failed = run_plan(plan, settings, quad, out, plots=not args.no_plots)
    if args.bag:  # the loop's topics at their simulated stamps (flmpc_ros.ros.bag)
        from flmpc_ros.ros.bag import write_trace_bag
        for scenario, runs in results.items():
            for name, run in runs.items():
                write_trace_bag(run['trace'], out / 'bag' / f'{scenario}_{name}')
    write_outputs(results, out, settings['solver'])
    print(summary_table(results))
    return 1 if failed else 0


def prepare(args):
    """Load and check every input before anything runs; raise on the first problem."""
    settings = load_controller_settings(args.config)
    quad = load_quadrotor_params(args.quadrotor)
    scenarios = load_scenarios(args.case, args.scenario)
    plan = []
    for scenario in scenarios:
        plant_steps_per_control_step(scenario.plant_rate_hz, settings['ts'])
        names = tuple(args.controllers) if args.controllers else scenario.controllers
        check_controllers(names, settings, quad)
        plan.append((scenario, names))
    return settings, quad, plan


def load_scenarios(cases, files):
    """Load the scenarios asked for, shipped cases first; names must be unique."""
    if not cases and not files:
        cases = DEFAULT_CASES
    paths = [builtin_scenario_path(case) for case in cases or ()]
    paths += [Path(name) for name in files or ()]
    scenarios = []
    for path in paths:
        if not path.is_file():
            raise InputError(f'{path}: no such scenario file')
        scenarios.append(load_scenario(path))
    names = [scenario.name for scenario in scenarios]
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise InputError(f'scenario name(s) given twice: {duplicates} (outputs would clash)')
    return scenarios


def check_controllers(names, settings, quad):
    """Check every name is known and buildable with these settings."""
    make_controller = _controller_factory()
    for name in names:
        if name not in TORQUE_CONTROLLER_NAMES:
            raise InputError(f'unknown controller {name!r}; expected any of '
                             f'{", ".join(TORQUE_CONTROLLER_NAMES)}')
        make_controller(name, settings.replace(controller_type=name), quad)


def _controller_factory():
    # Imported here: the controllers pull in osqp/scipy, which --help does not need.
    from flmpc_ros.core.controllers import make_controller
    return make_controller


def run_plan(plan, settings, quad, out: Path, plots: bool = True):
    """Run every (scenario, controller); return ({scenario: {controller: run}}, failed)."""
    make_controller = _controller_factory()
    total = sum(len(names) for _, names in plan)
    results, failed, index = {}, False, 0
    for scenario, names in plan:
        runs = results.setdefault(scenario.name, {})
        for name in names:
            index += 1
            progress = f'[{index}/{total}] {scenario.name} / {name} ...'
            print(progress, end=' ', file=sys.stderr, flush=True)
            start = time.perf_counter()
            controller = make_controller(name, settings.replace(controller_type=name), quad)
            try:
                trace = run_closed_loop(scenario, controller, quad, settings['ts'])
            except (ValueError, FloatingPointError) as error:
                print(f'FAILED: {error}', file=sys.stderr)
                failed = True
                continue
            print(f'{time.perf_counter() - start:.1f} s', file=sys.stderr)
            metrics = compute_metrics(trace, scenario, settings['torque_max'],
                                      settings['rate_max'])
            runs[name] = {'trace': trace, 'metrics': metrics}
            write_csv(trace, out / f'{scenario.name}_{name}.csv')
        if plots and runs:
            from flmpc_ros.sim.plotting import plot_scenario
            plot_scenario(scenario, {name: run['trace'] for name, run in runs.items()},
                          settings['torque_max'], settings['rate_max'],
                          out / f'{scenario.name}.png')
    return results, failed


def write_csv(trace, path: Path):
    """Write the plant-rate trace of one run as CSV with a header line."""
    table = np.column_stack((trace.t, trace.reference, trace.state, trace.torque,
                             trace.disturbance))
    np.savetxt(path, table, delimiter=',', header=','.join(CSV_COLUMNS), comments='',
               fmt='%.9g')


def write_outputs(results, out: Path, solver: str):
    """Write metrics.json, and table2.md when case 2 was run (``solver``: the MPCs' QP solver)."""
    metrics = {scenario: {name: run['metrics'] for name, run in runs.items()}
               for scenario, runs in results.items()}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    if results.get(TABLE2_SCENARIO):
        (out / 'table2.md').write_text(table2_markdown(metrics[TABLE2_SCENARIO], solver))


def table2_markdown(case2_metrics, solver: str) -> str:
    """Render case 2 of this project beside the paper's Table 2 (MPC QPs by ``solver``)."""
    ours = f'Python/{solver.upper()}'
    lines = [
        '# Table 2 (case 2): this project beside the paper',
        '',
        '"Response time" is read as the 2 % settling time of each axis after its step '
        '(definitions: `flmpc_ros/sim/metrics.py`); overshoot is in % of the step. '
        'Computation times are not comparable across rows: the paper reports MATLAB '
        '`quadprog` on an Intel i5-9400F; this project reports the wall time of one '
        f'{ours} `controller.step` call on this machine ({machine_description()}; the '
        'cascaded baseline solves no QP).',
        '',
        '| source | controller | response time roll/pitch/yaw (s) '
        '| overshoot roll/pitch/yaw (%) | mean computation time (ms) |',
        '|---|---|---|---|---|',
    ]
    for name, (settle, overshoot, step_ms) in PAPER_TABLE2.items():
        lines.append(f'| paper (MATLAB quadprog, i5-9400F) | {name.upper()} '
                     f'| {_slashed(settle, "{:.2f}")} | {_slashed(overshoot, "{:.2f}")} '
                     f'| {step_ms:.2f} |')
    for name, metrics in case2_metrics.items():
        settle = [metrics['settling_time_s'][axis] for axis in ('roll', 'pitch', 'yaw')]
        overshoot = [metrics['overshoot_pct'][axis] for axis in ('roll', 'pitch', 'yaw')]
        lines.append(f'| this project ({ours}, this machine) | {name.upper()} '
                     f'| {_slashed(settle, "{:.2f}")} | {_slashed(overshoot, "{:.2f}")} '
                     f'| {_number(metrics["step_time_ms"]["mean"], "{:.3f}")} |')
    return '\n'.join(lines) + '\n'


def machine_description() -> str:
    """Describe the CPU (from /proc/cpuinfo where there is one) and Python version."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return f'{cpu}, Python {platform.python_version()}'


def summary_table(results) -> str:
    """Format one line per run: settling, overshoot, rms, violations, failures, step ms."""
    header = (f'{"scenario":<10} {"controller":<9} {"settling r/p/y (s)":<20} '
              f'{"overshoot r/p/y (%)":<20} {"rms r/p/y (rad)":<22} {"viol":>5} '
              f'{"fail":>5} {"med ms":>7}')
    lines = [header, '-' * len(header)]
    for scenario, runs in results.items():
        for name, run in runs.items():
            m = run['metrics']
            axes = ('roll', 'pitch', 'yaw')
            lines.append(
                f'{scenario:<10} {name:<9} '
                f'{_slashed([m["settling_time_s"][a] for a in axes], "{:.2f}"):<20} '
                f'{_slashed([m["overshoot_pct"][a] for a in axes], "{:.1f}"):<20} '
                f'{_slashed([m["rms_error_rad"][a] for a in axes], "{:.3f}"):<22} '
                f'{m["constraint_violations"]:>5} {m["solver_failures"]:>5} '
                f'{_number(m["step_time_ms"]["median"], "{:.3f}"):>7}')
    return '\n'.join(lines)


def _number(value, pattern: str) -> str:
    return '-' if value is None else pattern.format(value)


def _slashed(values, pattern: str) -> str:
    return ' / '.join(_number(value, pattern) for value in values)


if __name__ == '__main__':
    sys.exit(main())
