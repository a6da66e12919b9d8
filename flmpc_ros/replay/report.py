"""
The report of flmpc-replay: figures (metrics.json), text lines, CSV files and plots.

``summary`` turns a ``ReplayResult`` into the metrics.json entry of one controller,
``report_lines`` into the text report, ``write_outputs`` writes them all.
"""

import json
from pathlib import Path

from flmpc_ros.replay.engine import (AXES, BOUND_TOLERANCE, ReplayResult, STATE_AXES,
                                     VIOLATION_TOLERANCE)
from flmpc_ros.replay.logs import FlightLog
from flmpc_ros.sim.metrics import step_time_stats, wrap_angle
import numpy as np


def _axes(values, pattern='{:.4g}', names=AXES) -> str:
    return ', '.join(f'{name} {pattern.format(v)}' for name, v in zip(names, values))


def summary(log: FlightLog, settings, result: ReplayResult) -> dict:
    """Return the replay's figures (the metrics.json entry of this controller)."""
    ok, torque = result.ok, result.torque
    torque_max = np.asarray(settings['torque_max'], dtype=float)
    rate_max = np.asarray(settings['rate_max'], dtype=float)
    valid = torque[ok]
    at_torque_bound = np.abs(valid) >= torque_max * (1.0 - BOUND_TOLERANCE)
    at_rate_bound = np.abs(result.predicted_rates[ok]) >= rate_max * (1.0 - BOUND_TOLERANCE)
    logged_rates = result.state[ok, 3:6]
    both = ok & np.all(np.isfinite(result.px4_torque), axis=1)
    difference = torque[both] - result.px4_torque[both]
    figures = {
        'log': log.source, 'memory': result.memory, 'reference': result.reference_from,
        'steps': int(len(result.t)), 'steps_run': int(np.count_nonzero(ok)),
        'skipped': dict(result.skips),
        'steps_at_torque_bound': _counts(np.count_nonzero(at_torque_bound, axis=0)),
        'steps_at_rate_bound_predicted': _counts(np.count_nonzero(at_rate_bound, axis=0)),
        'logged_steps_beyond_rate_bound': _counts(
            np.count_nonzero(np.abs(logged_rates) > rate_max * (1.0 + VIOLATION_TOLERANCE),
                             axis=0)),
        'max_abs_torque_nm': _list(np.max(np.abs(valid), axis=0) if len(valid) else [None] * 3),
        'max_abs_rate_rad_s': _list(np.max(np.abs(logged_rates), axis=0)
                                    if len(logged_rates) else [None] * 3),
        'solver_failures': int(np.count_nonzero(result.fallback)),
        'statuses': dict(result.statuses),
        'step_time_ms': step_time_stats(result.step_time_s[ok]),
        'qp_time_ms': step_time_stats(result.qp_time_s[ok]),
        'torque_vs_logged': {
            'steps': int(np.count_nonzero(both)),
            'rms_difference_nm': _per_axis(np.sqrt(np.mean(difference ** 2, axis=0))
                                           if len(difference) else [None] * 3),
            'mean_controller_nm': _per_axis(np.mean(torque[both], axis=0)
                                            if np.any(both) else [None] * 3),
            'mean_logged_nm': _per_axis(np.mean(result.px4_torque[both], axis=0)
                                        if np.any(both) else [None] * 3)},
        'rms_error_rad': _per_axis(np.sqrt(np.mean(_tracking(result)[ok] ** 2, axis=0))
                                   if np.any(ok) else [None] * 3),
        'log_issues': dict(log.issues.counts),
    }
    prediction = result.prediction
    if prediction['available']:
        errors = prediction['errors']
        figures['one_step_prediction_error'] = {
            'intervals': int(len(errors)), 'median_interval_s': prediction['median_interval_s'],
            'skipped': dict(prediction['skipped']),
            'rms': dict(zip(STATE_AXES, _list(np.sqrt(np.mean(errors ** 2, axis=0))))),
            'mean': dict(zip(STATE_AXES, _list(np.mean(errors, axis=0)))),
            'max_abs': dict(zip(STATE_AXES, _list(np.max(np.abs(errors), axis=0))))}
    else:
        figures['one_step_prediction_error'] = {'intervals': 0, 'reason': prediction['reason']}
    return figures


def _tracking(result) -> np.ndarray:
    error = result.state[:, 0:3] - result.reference
    error[:, 2] = wrap_angle(error[:, 2])
    return error


def _list(values) -> list:
    return [None if v is None or not np.isfinite(v) else float(v) for v in values]


def _per_axis(values) -> dict:
    return dict(zip(AXES, _list(values)))


def _counts(values) -> dict:
    return dict(zip(AXES, (int(v) for v in values)))


def report_lines(log: FlightLog, controller_name, settings, result, closed, scale) -> list:
    """Return the printed report."""
    figures = summary(log, settings, result)
    result.figures = figures
    lines = [f'flmpc-replay {log.source} ({log.kind}, {log.duration_s:.2f} s), '
             f'controller {controller_name}, Ts {float(settings["ts"]) * 1e3:g} ms']
    lines.append('  read: ' + ', '.join(f'{k} <- {v}' for k, v in log.topics.items()))
    lines.append(f'  samples: attitude {len(log.attitude)} (median period '
                 f'{log.attitude.median_period() * 1e3:.1f} ms), rates {len(log.rates)}, '
                 f'attitude setpoint {_count(log.attitude_setpoint)}, rate setpoint '
                 f'{_count(log.rate_setpoint)}, torque {_count(log.torque)}')
    issues = log.issues.lines()
    lines.append('  log issues: ' + ('; '.join(issues) if issues else 'none'))
    lines.append(f'  memory: {result.memory}')
    lines.append(f'  reference: {result.reference_from}')
    if log.torque_normalized and log.torque is not None:
        lines.append(f'  PX4 torque scaled by torque_max_nm {_axes(scale, "{:g}")}')
    lines.append(f'  steps: {figures["steps_run"]} run of {figures["steps"]}' + (
        ' (skipped: ' + ', '.join(f'{k} {v}' for k, v in figures['skipped'].items()) + ')'
        if figures['skipped'] else ''))
    for text in result.refused:
        lines.append(f'    refused {text}')
    compare = figures['torque_vs_logged']
    if compare['steps']:
        lines.append(f'  torque vs logged ({compare["steps"]} steps): RMS difference N*m '
                     f'{_axes(compare["rms_difference_nm"].values())}; mean controller '
                     f'{_axes(compare["mean_controller_nm"].values())}; mean logged '
                     f'{_axes(compare["mean_logged_nm"].values())}')
    else:
        lines.append('  torque vs logged: the log has no torque setpoint')
    lines.append(f'  at the torque bound: {_axes(figures["steps_at_torque_bound"].values(), "{}")}'
                 f' steps; predicted rate at its bound: '
                 f'{_axes(figures["steps_at_rate_bound_predicted"].values(), "{}")}; logged rate '
                 f'beyond it: {_axes(figures["logged_steps_beyond_rate_bound"].values(), "{}")}')
    step = figures['step_time_ms']
    lines.append(f'  solver fallbacks: {figures["solver_failures"]}; statuses: ' + ', '.join(
        f'{k} {v}' for k, v in figures['statuses'].items()))
    if step['median'] is not None:
        lines.append(f'  step time ms: mean {step["mean"]:.3f}, median {step["median"]:.3f}, '
                     f'p99 {step["p99"]:.3f}, max {step["max"]:.3f}')
    prediction = figures['one_step_prediction_error']
    if prediction['intervals']:
        lines.append(f'  one-step prediction error ({prediction["intervals"]} intervals, '
                     f'median {prediction["median_interval_s"] * 1e3:.1f} ms, model minus next '
                     'recorded state), RMS: '
                     f'{_axes(prediction["rms"].values(), "{:.3g}", STATE_AXES)} (rad, rad/s)')
        lines.append(f'    mean: {_axes(prediction["mean"].values(), "{:.3g}", STATE_AXES)}; '
                     f'max: {_axes(prediction["max_abs"].values(), "{:.3g}", STATE_AXES)}')
        if prediction['skipped']:
            lines.append('    left out: ' + ', '.join(
                f'{k} {v}' for k, v in prediction['skipped'].items()))
    else:
        lines.append(f'  one-step prediction error: not computed ({prediction["reason"]})')
    if closed is not None:
        if closed['available']:
            lines.append("  closed loop on the log's setpoints: tracking RMS rad simulated "
                         f'{_axes(closed["simulated_rms_rad"])}; logged vehicle '
                         f'{_axes(closed["logged_rms_rad"])}')
            lines.append(f'    max abs rad simulated {_axes(closed["simulated_max_rad"])}; '
                         f'logged {_axes(closed["logged_max_rad"])}')
        else:
            lines.append(f'  closed loop: not run ({closed["reason"]})')
    return lines


def _count(stream) -> str:
    return 'none' if stream is None else str(len(stream))


# ----- outputs ------------------------------------------------------------------------


def write_outputs(out: Path, log, controller_name, settings, result, closed, lines,
                  plots=True):
    """Write report.txt, metrics.json, replay.csv and the figures."""
    name = Path(log.source).stem
    figures = dict(result.figures)
    if closed is not None and closed['available']:
        figures['closed_loop'] = {
            'simulated_rms_error_rad': _per_axis(closed['simulated_rms_rad']),
            'logged_rms_error_rad': _per_axis(closed['logged_rms_rad'])}
    (out / 'report.txt').write_text('\n'.join(lines) + '\n')
    (out / 'metrics.json').write_text(json.dumps({name: {controller_name: figures}},
                                                 indent=2) + '\n')
    columns = ('t', 'phi', 'theta', 'psi', 'p', 'q', 'r', 'phi_ref', 'theta_ref', 'psi_ref',
               'U1', 'U2', 'U3', 'U1_logged', 'U2_logged', 'U3_logged')
    table = np.column_stack((result.t, result.state, result.reference,
                             result.torque, result.px4_torque))
    np.savetxt(out / 'replay.csv', table, delimiter=',', header=','.join(columns),
               comments='', fmt='%.9g')
    if closed is not None and closed['available']:
        from flmpc_ros.sim.reproduce import write_csv
        write_csv(closed['trace'], out / 'closed_loop.csv')
    if plots:
        plot_replay(out, log, controller_name, settings, result, closed)


def plot_replay(out: Path, log, controller_name, settings, result, closed):
    """Draw replay.png (attitude, torque beside PX4's, step time) and the error figures."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    t = result.t
    figure, axes = plt.subplots(4, 3, figsize=(14, 11), sharex=True)
    for i, axis in enumerate(AXES):
        axes[0, i].plot(t, np.degrees(result.state[:, i]), label='logged')
        axes[0, i].plot(t, np.degrees(result.reference[:, i]), '--', label='setpoint')
        axes[0, i].set_title(f'{axis} (deg)')
        axes[1, i].plot(t, np.degrees(result.state[:, 3 + i]), label='logged rate')
        axes[1, i].set_title(f'{STATE_AXES[3 + i]} (deg/s)')
        axes[2, i].plot(t, result.torque[:, i], label=controller_name)
        axes[2, i].plot(t, result.px4_torque[:, i], label='logged (applied)')
        bound = float(np.asarray(settings['torque_max'], dtype=float)[i])
        if np.nanmax(np.abs(np.r_[result.torque[:, i], result.px4_torque[:, i], 0.0])) \
                > 0.2 * bound:   # the bounds only where they do not flatten the curves
            axes[2, i].axhline(bound, color='grey', lw=0.5)
            axes[2, i].axhline(-bound, color='grey', lw=0.5)
        axes[2, i].set_title(f'U{i + 1} (N*m)')
    axes[0, 0].legend(fontsize=8)
    axes[2, 0].legend(fontsize=8)
    axes[3, 0].plot(t, 1e3 * result.step_time_s, '.', ms=2)
    axes[3, 0].set_title('step time (ms)')
    axes[3, 1].plot(t, result.fallback.astype(int), '.', ms=2)
    axes[3, 1].set_title('solver fallback (1 = yes)')
    axes[3, 2].plot(t, np.degrees(_tracking(result)))
    axes[3, 2].set_title('logged attitude - setpoint (deg)')
    for a in axes[3]:
        a.set_xlabel('t (s)')
    figure.suptitle(f'{Path(log.source).name}: {controller_name} open loop, '
                    f'memory {result.memory}', fontsize=9)
    figure.tight_layout()
    figure.savefig(out / 'replay.png', dpi=90)
    plt.close(figure)
    prediction = result.prediction
    if prediction['available']:
        figure, axes = plt.subplots(2, 3, figsize=(12, 6))
        for i, name in enumerate(STATE_AXES):
            axes[i // 3, i % 3].hist(prediction['errors'][:, i], bins=50)
            axes[i // 3, i % 3].set_title(f'{name}: model - next recorded')
        figure.tight_layout()
        figure.savefig(out / 'prediction_error.png', dpi=90)
        plt.close(figure)
    if closed is not None and closed['available']:
        trace = closed['trace']
        figure, axes = plt.subplots(1, 3, figsize=(14, 4))
        for i, axis in enumerate(AXES):
            axes[i].plot(trace.t, np.degrees(trace.reference[:, i]), '--', label='setpoint')
            axes[i].plot(trace.t, np.degrees(trace.state[:, i]), label=f'{controller_name} (sim)')
            axes[i].plot(log.attitude.t - log.attitude.t[0], np.degrees(log.attitude.values[:, i]),
                         label='logged vehicle')
            axes[i].set_title(f'{axis} (deg)')
        axes[0].legend(fontsize=8)
        figure.tight_layout()
        figure.savefig(out / 'closed_loop.png', dpi=90)
        plt.close(figure)
