"""
The model-mismatch family: every controller against plants whose inertia is off.

``flmpc-reproduce --family [FILE]`` (default ``config/scenarios/mismatch_family.yaml``)
expands the scenario's ``family`` block (``flmpc_ros.sim.scenario.expand_family``) and
runs each controller of ``FAMILY_CONTROLLERS`` (and do-mpc's NMPC where the bench extra
is installed) on each run, on the nonlinear plant. It writes ``family.md`` (the table),
``family.json`` (every figure) and ``family.png`` (max |omega| / omega_max against the
scale), and prints the table.

Per run: ``max_rate_ratio`` = max over axes and samples of |omega_i| / omega_max,i;
``violations`` as ``flmpc_ros.sim.metrics`` counts them (samples more than 1 % over a
bound); ``settling_ratio`` = max over the axes of the settling time over that of the same
controller and variant at scale 1 (the nominal plant); ``estimate_error`` = max over the
axes of |I_estimated / I_plant - 1| at the end of the run (controllers with an estimator).
``flmpc-bench`` replays the family too (``bench_family``).
"""

from dataclasses import replace
import importlib.util
import json
from pathlib import Path
import sys
import time

from flmpc_ros.sim.metrics import AXES, compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, expand_family, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np

FAMILY_SCENARIO = 'mismatch_family'
FAMILY_CONTROLLERS = {  # row name: (controller type, setting overrides)
    'flmpc': ('flmpc', {'estimator': 'none'}),       # the paper's FLMPC
    'flmpc_rls': ('flmpc', {'estimator': 'rls'}),    # with the online estimate
    'ampc': ('ampc', {'estimator': 'none'}),
    'ampc_rls': ('ampc', {'estimator': 'rls'}),
    'lmpc': ('lmpc', {}),
    'cascaded': ('cascaded', {}),
}
PEER = 'dompc'  # do-mpc's NMPC, with the bench extra (scripts/bench.sh)
QUICK_SCALES = (0.7, 1.0, 1.3)
QUICK_DURATION_S = 1.0


def peer_available() -> bool:
    """Return whether do-mpc (the bench extra) is installed."""
    return importlib.util.find_spec('do_mpc') is not None


def family_controllers(peers: bool = True):
    """Return the row names: ``FAMILY_CONTROLLERS`` and do-mpc's NMPC when installed."""
    return list(FAMILY_CONTROLLERS) + ([PEER] if peers and peer_available() else [])


def build_controller(name, settings, quad):
    """Build the controller of a family row."""
    if name == PEER:
        from flmpc_ros.bench.peers import make_peer
        return make_peer(name, settings, quad)
    from flmpc_ros.core.controllers import make_controller
    kind, overrides = FAMILY_CONTROLLERS[name]
    return make_controller(kind, settings.updated({'controller_type': kind, **overrides}), quad)


class _EstimatorClock:
    """A controller that also records its estimator's time of each step (for the bench)."""

    def __init__(self, controller):
        self._controller = controller
        self.estimator_times = []

    def __getattr__(self, name):
        return getattr(self._controller, name)

    def step(self, state, reference):
        result = self._controller.step(state, reference)
        self.estimator_times.append(getattr(self._controller, 'estimator_time_s', 0.0))
        return result


def run_family(scenario, settings, quad, names, progress=True):
    """Run every controller on every run of the family; return one row (dict) per run."""
    runs = expand_family(scenario, quad)
    rows = []
    for index, (variant, scale, run) in enumerate(runs):
        for name in names:
            if progress:
                print(f'[family {index + 1}/{len(runs)}] {run.name} / {name}', file=sys.stderr,
                      flush=True)
            controller = _EstimatorClock(build_controller(name, settings, quad))
            trace = run_closed_loop(run, controller, quad, settings['ts'])
            rows.append(_row(name, variant, scale, run, trace, controller, settings))
    _add_settling_ratios(rows)
    return rows


def _row(name, variant, scale, run, trace, controller, settings):
    metrics = compute_metrics(trace, run, settings['torque_max'], settings['rate_max'])
    ratio = np.max(np.abs(trace.state[:, 3:6]) / settings['rate_max'])
    estimated = getattr(controller, 'estimator', None) is not None
    error = np.max(np.abs(trace.estimated_inertia[-1] / trace.plant_inertia[-1] - 1.0))
    return {
        'controller': name, 'variant': variant, 'scale': float(scale), 'scenario': run.name,
        'max_rate_ratio': float(ratio), 'violations': metrics['constraint_violations'],
        'settling_time_s': metrics['settling_time_s'], 'overshoot_pct': metrics['overshoot_pct'],
        'solver_failures': metrics['solver_failures'],
        'estimate_error': float(error) if estimated else None,
        'step_ms_median': metrics['step_time_ms']['median'],
        'estimator_ms_median': float(np.median(controller.estimator_times)) * 1e3
        if estimated else None,
    }


def _add_settling_ratios(rows):
    nominal = {(row['controller'], row['variant']): row['settling_time_s']
               for row in rows if row['scale'] == 1.0}
    for row in rows:
        reference = nominal.get((row['controller'], row['variant']))
        ratios = [row['settling_time_s'][axis] / reference[axis] for axis in AXES
                  if reference and reference[axis] and row['settling_time_s'][axis] is not None]
        unsettled = any(row['settling_time_s'][axis] is None for axis in AXES)
        row['settling_ratio'] = None if unsettled or not ratios else float(max(ratios))


def family_markdown(rows, scenario) -> str:
    """Render the table: per controller and variant, max |omega| / omega_max (violations)."""
    scales = sorted({row['scale'] for row in rows})
    lines = [
        f'# Model-mismatch family ({scenario.name})', '',
        f'{scenario.description}. Each cell: max |omega| / omega_max over the run and, in '
        'brackets, the plant samples more than 1 % over a bound; then the worst settling '
        'time over that of the same controller on the nominal plant (scale 1.0), and the '
        "estimate's final error where there is an estimator. Measured on the nonlinear "
        'plant (`flmpc_ros.sim.simulation.run_closed_loop`).', '',
        '| controller | variant | ' + ' | '.join(f'x{scale:g}' for scale in scales)
        + ' | worst settling ratio | worst estimate error |',
        '|---|---|' + '---|' * (len(scales) + 2),
    ]
    keys = []
    for row in rows:
        if (row['controller'], row['variant']) not in keys:
            keys.append((row['controller'], row['variant']))
    for name, variant in keys:
        mine = {row['scale']: row for row in rows
                if row['controller'] == name and row['variant'] == variant}
        cells = [f'{mine[s]["max_rate_ratio"]:.3f} ({mine[s]["violations"]})' if s in mine
                 else '-' for s in scales]
        settling = [row['settling_ratio'] for row in mine.values()]
        worst = '-' if any(v is None for v in settling) else f'{max(settling):.3f}'
        errors = [row['estimate_error'] for row in mine.values()
                  if row['estimate_error'] is not None]
        error = f'{100 * max(errors):.2f} %' if errors else '-'
        lines.append(f'| {name} | {variant} | ' + ' | '.join(cells) + f' | {worst} | {error} |')
    return '\n'.join(lines) + '\n'


def plot_family(rows, path) -> Path:
    """Plot max |omega| / omega_max against the scale, one panel per variant."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    variants = list(dict.fromkeys(row['variant'] for row in rows))
    figure = Figure(figsize=(4.2 * len(variants), 3.4), layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(variants), squeeze=False)[0]
    for axis, variant in zip(axes, variants):
        names = list(dict.fromkeys(row['controller'] for row in rows))
        for name in names:
            mine = sorted((row['scale'], row['max_rate_ratio']) for row in rows
                          if row['controller'] == name and row['variant'] == variant)
            axis.plot(*zip(*mine), marker='o', markersize=3, label=name)
        axis.axhline(1.01, color='k', linestyle='--', linewidth=0.8)
        axis.set_title(variant, fontsize=10)
        axis.set_xlabel('plant inertia / nominal')
        axis.set_ylabel(r'max $|\omega| / \omega_{max}$')
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=80)
    return path


def main_family(args, settings, quad) -> int:
    """Run ``flmpc-reproduce --family``: write family.md, family.json, family.png."""
    source = Path(args.family) if args.family else builtin_scenario_path(FAMILY_SCENARIO)
    scenario = load_scenario(source)
    names = args.controllers or family_controllers()
    unknown = [name for name in names if name not in FAMILY_CONTROLLERS and name != PEER]
    if unknown:
        print(f'flmpc-reproduce: error: unknown family controller(s) {unknown}; expected any '
              f'of {", ".join(FAMILY_CONTROLLERS)}, {PEER}', file=sys.stderr)
        return 2
    rows = run_family(scenario, settings, quad, names)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = family_markdown(rows, scenario)
    (out / 'family.md').write_text(table)
    (out / 'family.json').write_text(json.dumps(rows, indent=2) + '\n')
    if not args.no_plots:
        plot_family(rows, out / 'family.png')
    print(table)
    return 0


def bench_family(settings, quad, quick: bool, peers: bool = True) -> dict:
    """
    Replay the family in closed loop for ``flmpc-bench``; print and return its summary.

    Per controller: the violations summed over the runs, the runs with any, the worst
    max |omega| / omega_max, the median step time; for the estimator, its median share
    of the step time and FLMPC's median step with it over FLMPC's without.
    """
    scenario = load_scenario(builtin_scenario_path(FAMILY_SCENARIO))
    if quick:
        scenario = replace(scenario, duration_s=QUICK_DURATION_S,
                           family=replace(scenario.family, scales=QUICK_SCALES))
    print(f'[bench] {scenario.name}: the model-mismatch family', file=sys.stderr, flush=True)
    start = time.perf_counter()
    rows = run_family(scenario, settings, quad, family_controllers(peers), progress=False)
    summary = {}
    for name in dict.fromkeys(row['controller'] for row in rows):
        mine = [row for row in rows if row['controller'] == name]
        summary[name] = {
            'violations': int(sum(row['violations'] for row in mine)),
            'runs_with_violations': int(sum(row['violations'] > 0 for row in mine)),
            'runs': len(mine),
            'worst_max_rate_ratio': max(row['max_rate_ratio'] for row in mine),
            'step_ms_median': float(np.median([row['step_ms_median'] for row in mine])),
        }
        shares = [row['estimator_ms_median'] / row['step_ms_median'] for row in mine
                  if row['estimator_ms_median'] is not None]
        if shares:
            summary[name]['estimator_share_of_step'] = float(np.median(shares))
    if 'flmpc' in summary and 'flmpc_rls' in summary:
        summary['flmpc_rls']['step_over_flmpc'] = \
            summary['flmpc_rls']['step_ms_median'] / summary['flmpc']['step_ms_median']
    lines = [f'{scenario.name}: {len(rows) // len(summary)} runs per controller, closed loop '
             f'({time.perf_counter() - start:.0f} s)',
             f'  {"controller":<12} {"viol":>6} {"runs":>7} {"worst":>7} {"med ms":>8} '
             f'{"est share":>9} {"vs flmpc":>8}']
    for name, entry in summary.items():
        share = entry.get('estimator_share_of_step')
        versus = entry.get('step_over_flmpc')
        lines.append(f'  {name:<12} {entry["violations"]:>6} '
                     f'{entry["runs_with_violations"]:>3}/{entry["runs"]:<3} '
                     f'{entry["worst_max_rate_ratio"]:>7.3f} {entry["step_ms_median"]:>8.4f} '
                     f'{"-" if share is None else f"{100 * share:.1f} %":>9} '
                     f'{"-" if versus is None else f"{versus:.3f}":>8}')
    print('\n'.join(lines))
    return summary
