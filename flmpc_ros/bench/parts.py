"""
flmpc-bench parts: where the time of one MPC step goes.

Usage: ``flmpc-bench parts [--quick] [--out DIR]``.

An MPC step (``IncrementalMPC.step``) is five pieces: the input checks
(``_prepare``), the state the QP is written in (``_linearize``: FLMPC's z, AMPC's
re-linearization), the QP build (one compiled kernel), the solver (its ``update`` and
``solve``) and the outputs (one compiled kernel); the rest is the step's own
bookkeeping (the fallback rule, StepInfo). The states of a closed-loop case-2 FLMPC
run are replayed and each piece is timed around its call (the timing wrappers' own
cost counts in "rest", not in the pieces).

For the two kernels, the cost of calling them from Python is measured apart: the
same arguments are handed to a compiled function that does nothing. What is left is
the compiled arithmetic, the work itself. Its ratio to the solver's own time (what
the bench's QP floor counts) says what the step would cost against its solve with no
Python around it at all; a lower bound, since that solver time is itself measured
around the solver's Python call.

After the pieces, the bounds (``bench_bounds``): DAQP's C entry on the recorded QPs,
the least a Python step costs, AMPC's re-linearisation in its pieces, and from them
the best step this design could reach and its ratios (the speed targets' bounds).
"""

import argparse
from contextlib import contextmanager
import json
from pathlib import Path
import time

from flmpc_ros.bench import bounds as bench_bounds
from flmpc_ros.bench.budgets import format_verdicts, parts_budgets, verdicts
from flmpc_ros.bench.replay import build, recorded_states
from flmpc_ros.core.compiled import kernel
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import mpc
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
import numpy as np

CONTROLLERS = ('flmpc_exact', 'flmpc_exact_osqp', 'ampc')
PIECES = ('input checks', 'linearize', 'qp build', 'solver', 'outputs')
KERNELS = {'qp build': ('flmpc_qp_kernel', 'box_qp_kernel'), 'outputs': ('step_outputs_kernel',)}
REPEATS = 50  # calls of a kernel on one state, for its arithmetic alone


@kernel
def call_cost_kernel(*arguments):
    """Do nothing: calling this with a kernel's arguments costs what calling that kernel does."""
    return len(arguments)


def build_parser():
    parser = argparse.ArgumentParser(prog='flmpc-bench parts', description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true', help='a few states only (CI)')
    parser.add_argument('--out', default='out/bench', help='directory for parts.json')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    settings, quad = load_controller_settings(), load_quadrotor_params()
    states, references = recorded_states(load_scenario(builtin_scenario_path(2)), settings, quad)
    if args.quick:
        states, references = states[:20], references[:20]
    report = {name: time_pieces(build(name, settings, quad), states, references)
              for name in CONTROLLERS}
    report['bounds'] = measure_bounds(settings, quad, states, references, report)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'parts.json').write_text(json.dumps(report, indent=2))
    print(format_parts(report))
    print(format_bounds(report['bounds']))
    results = {f'{name}: {budget}': met for name in CONTROLLERS
               for budget, met in verdicts(parts_budgets(PIECES), report[name]).items()}
    print('\n'.join(format_verdicts(results)))
    return 0


def measure_bounds(settings, quad, states, references, parts):
    """
    Measure the best step of FLMPC exact and AMPC (DAQP): see ``bench_bounds``.

    Each best step is the least Python step + today's compiled arithmetic (``parts``;
    AMPC's re-linearisation too) + the solve by DAQP's C entry; AMPC's is given once
    with scipy's expm (as today) and once with an expm that costs nothing.
    """
    limit = settings['daqp.iter_limit']
    bounds = {'least python step': bench_bounds.least_step_time(states, references)}
    for name in ('flmpc_exact', 'ampc'):
        recorded = bench_bounds.recorded_qps(build(name, settings, quad), states, references)
        bounds[name] = bench_bounds.solve_floors(recorded, limit)
        bounds[name]['arithmetic'] = compiled_arithmetic(parts[name])
    linearisation = ampc_linearisation(build('ampc', settings, quad), states, references)
    bounds['ampc'].update(linearisation)
    bounds['ampc']['arithmetic'] += sum(linearisation[name]
                                        for name in bench_bounds.AMPC_KERNELS)
    if 'c entry' not in bounds['flmpc_exact']:
        return bounds
    least = bounds['least python step']
    flmpc = bench_bounds.best_case(least, bounds['flmpc_exact']['arithmetic'],
                                   bounds['flmpc_exact']['c entry'])
    ampc = bench_bounds.best_case(least, bounds['ampc']['arithmetic'], bounds['ampc']['c entry'])
    bounds['best step'] = {'flmpc_exact': flmpc, 'ampc, no expm': ampc,
                           'ampc, scipy expm': ampc + linearisation['expm']}
    return bounds


def compiled_arithmetic(parts) -> float:
    """Return the compiled arithmetic of a step's kernels (us): each alone, less its call."""
    return sum(max(parts[f'{piece}: alone'] - parts[f'{piece}: call cost'], 0.0)
               for piece in KERNELS)


def ampc_linearisation(controller, states, references, kernel_and_call=None):
    """
    Replay AMPC and time the pieces of its re-linearisation.

    Returns the medians (us) of the compiled arithmetic of the affine model and of the
    condensing (the cost of their calls taken off) and of scipy's ``expm`` on its
    augmented matrix, each on the arguments of every tenth step.
    """
    kernel_and_call = kernel_and_call or _kernel_and_call
    names = bench_bounds.AMPC_KERNELS + ('expm',)
    originals = {name: getattr(mpc, name) for name in names}
    sampled = {name: [] for name in names}
    for name in names:
        setattr(mpc, name, _timed(originals[name], [], sampled[name]))
    try:
        for state, reference in zip(states, references):
            controller.step(state, reference)
    finally:
        for name, function in originals.items():
            setattr(mpc, name, function)
    report = {}
    for name in bench_bounds.AMPC_KERNELS:
        alone, call = kernel_and_call(sampled[name])
        report[name] = max(alone - call, 0.0)
    report['expm'] = kernel_and_call(sampled['expm'])[0]  # scipy's: no call to take off
    return report


def time_pieces(controller, states, references):
    """Replay the states; return the median of every piece, in microseconds."""
    times = {piece: [] for piece in PIECES + ('step', 'solver own')}
    calls = {piece: [] for piece in KERNELS}  # (arguments, kernel) of sampled steps
    with _timed_pieces(controller, times, calls):
        for state, reference in zip(states, references):
            start = time.perf_counter()
            _, info = controller.step(state, reference)
            times['step'].append(time.perf_counter() - start)
            times['solver own'].append(info.qp_time_s)
    # every piece runs once per step (the solver too: the replayed QPs are all sane)
    times['rest'] = np.array(times['step']) - sum(np.array(times[piece]) for piece in PIECES)
    medians = {piece: float(np.median(values)) * 1e6 for piece, values in times.items()}
    for piece, sampled in calls.items():
        medians[f'{piece}: alone'], medians[f'{piece}: call cost'] = _kernel_and_call(sampled)
    return medians


@contextmanager
def _timed_pieces(controller, times, calls):
    """Wrap the step's pieces in clocks for the duration of the block."""
    # a recovery supervisor passes attribute writes to its MPC: time (and restore) that one
    controller = getattr(controller, 'inner', controller)
    kernels = {name: getattr(mpc, name) for names in KERNELS.values() for name in names}
    controller._prepare = _timed(controller._prepare, times['input checks'])
    controller._linearize = _timed(controller._linearize, times['linearize'])
    controller.qp.update = _timed(controller.qp.update, times['solver'])
    controller.qp.solve = _timed(controller.qp.solve, times['solver'], merge=True)
    for piece, names in KERNELS.items():
        for name in names:
            setattr(mpc, name, _timed(kernels[name], times[piece], calls[piece]))
    try:
        yield
    finally:
        for name, function in kernels.items():
            setattr(mpc, name, function)
        for attribute in ('_prepare', '_linearize'):
            delattr(controller, attribute)
        del controller.qp.update, controller.qp.solve


def _timed(function, sink, calls=None, merge=False):
    """Return ``function`` timed into ``sink`` (``merge``: added to the last entry)."""
    def wrapper(*arguments, **keywords):
        start = time.perf_counter()
        result = function(*arguments, **keywords)
        elapsed = time.perf_counter() - start
        if merge:
            sink[-1] += elapsed
        else:
            sink.append(elapsed)
        if calls is not None and len(sink) % 10 == 1:  # every tenth step, for the call cost
            calls.append((function, _snapshot(arguments)))
        return result
    return wrapper


def _snapshot(arguments):
    """Copy the arrays among the arguments: the step goes on writing into its own."""
    if isinstance(arguments, tuple):
        return tuple(_snapshot(item) for item in arguments)
    return arguments.copy(order='K') if isinstance(arguments, np.ndarray) else arguments


def _kernel_and_call(sampled):
    """
    Return the medians (us) of the kernel and of the nothing-doing call.

    Each is called again and again on the arguments of every sampled step.
    """
    kernel_times, call_times = [], []
    for function, arguments in sampled:
        for target, sink in ((function, kernel_times), (call_cost_kernel, call_times)):
            target(*arguments)  # compiled for these types before the clock runs
            for _ in range(REPEATS):
                start = time.perf_counter()
                target(*arguments)
                sink.append(time.perf_counter() - start)
    return float(np.median(kernel_times)) * 1e6, float(np.median(call_times)) * 1e6


def format_parts(report) -> str:
    """Format the pieces per controller, and what the step would be with no Python."""
    lines = ['median per case-2 step (us); the kernels split into the cost of the call and '
             'the compiled arithmetic']
    for name, parts in report.items():
        if name not in CONTROLLERS:
            continue
        lines.append(f'  {name}: step {parts["step"]:.1f} (solver\'s own time '
                     f'{parts["solver own"]:.1f})')
        arithmetic = 0.0
        for piece in PIECES:
            text = f'    {piece:<14} {parts[piece]:>7.1f}'
            if piece in KERNELS:
                call = parts[f'{piece}: call cost']
                work = max(parts[f'{piece}: alone'] - call, 0.0)
                arithmetic += work
                text += (f'   alone {parts[f"{piece}: alone"]:.1f} = call {call:.1f}'
                         f' + arithmetic {work:.1f}')
            lines.append(text)
        lines.append(f'    {"rest":<14} {parts["rest"]:>7.1f}')
        solver = parts['solver own']  # what the bench's QP floor counts
        lines.append(f'    step / solver {parts["step"] / solver:.2f}; with no Python, '
                     f'(solver + arithmetic) / solver = {(solver + arithmetic) / solver:.2f}')
    return '\n'.join(lines)


def format_bounds(bounds) -> str:
    """Format the best steps and their ratios, the two speed targets' bounds."""
    lines = ['the best step (us; bench_bounds): the least Python step '
             f"{bounds['least python step']:.1f} + today's compiled arithmetic + the solve "
             "by DAQP's C entry"]
    for name in ('flmpc_exact', 'ampc'):
        floors = bounds[name]
        text = (f'  {name}: DAQP solve, its Python wrapper {floors["wrapper"]:.1f}, '
                f'arithmetic {floors["arithmetic"]:.1f}')
        if 'c entry' in floors:
            text += (f", C entry {floors['c entry']:.1f} (x as the wrapper's to "
                     f"{floors['c entry vs wrapper, largest |dx|']:.0e})")
        else:
            text += f'; C entry not measured: {floors["c entry unavailable"]}'
        lines.append(text)
    ampc = bounds['ampc']
    lines.append(f'  ampc re-linearisation: affine model {ampc["affine_model_kernel"]:.1f} + '
                 f'condensing {ampc["condense_kernel"]:.1f} (in its arithmetic), '
                 f'scipy expm {ampc["expm"]:.1f}')
    if 'best step' in bounds:
        lines += _format_best(bounds)
    return '\n'.join(lines)


def _format_best(bounds):
    best = bounds['best step']
    flmpc, c_floor = best['flmpc_exact'], bounds['flmpc_exact']['c entry']
    with_expm, without = best['ampc, scipy expm'], best['ampc, no expm']
    bare = bounds['least python step'] + c_floor  # as if the arithmetic cost nothing
    return [f'  FLMPC best step {flmpc:.1f} = {flmpc / c_floor:.2f}x its C solve '
            f"({flmpc / bounds['flmpc_exact']['wrapper']:.2f}x the wrapper's); with no "
            f'arithmetic at all {bare:.1f} = {bare / c_floor:.2f}x',
            f"  FLMPC / AMPC at their best: {flmpc / with_expm:.2f} (AMPC with scipy's expm, "
            f'{with_expm:.1f}) to {flmpc / without:.2f} (an expm for free, {without:.1f})']
