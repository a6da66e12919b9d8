"""
flmpc-replay: a controller over a recorded flight (PX4 ULog or rosbag2 bag), open loop.

Usage: ``flmpc-replay LOG [--controller NAME] [--config FILE] [--quadrotor FILE]
[--torque-max-nm X [Y Z]] [--state-topic TOPIC] [--closed-loop] [--out DIR] [--no-plots]``
(also ``python -m flmpc_ros.replay``).

Open loop (always): each recorded state, at its own timestamp, goes into the controller
(``--controller``, default flmpc) with the log's attitude setpoint held at that instant as
the reference (where the log has none, the measured attitude itself, so the controller
is asked to hold it); a torque comes out, and nothing of it reaches the vehicle. The
states are the attitude samples (``flmpc_ros.replay.logs``), thinned to at least
``STEP_SPACING`` control periods apart when the log is faster than the controller; the
body rates are interpolated to each attitude stamp.

The incremental MPCs integrate their own past input (z[k-1], v[k-1] or x[k-1], U[k-1]);
replayed against a vehicle that never received that input they wind up. So where the
log holds the torque really applied (PX4's ``vehicle_torque_setpoint`` times
``--torque-max-nm``, or a bag's ``command/torque``), each step is first seeded with it
(``seed``: the state as if the last applied torque had been held over one period);
without it, or for a controller without ``seed`` (the cascaded one), the controller's
memory is reset before every step. The report states which was used.

Reports (stdout, and ``report.txt``): the log's cleaning counts (dropouts, duplicate
timestamps, sign flips, non-finite samples), the torque next to PX4's (RMS difference
per axis), steps at the torque bound and with a predicted rate at its bound, solver
fallbacks and step times, and the one-step prediction error: the plant model
(``flmpc_ros.core.model``, ``--quadrotor``) integrated from each recorded state over the
interval to the next one with the applied torque held as logged, minus the next recorded
state, per axis (only with an applied torque: without it the model has no input).

``--closed-loop`` also flies the log's attitude setpoints as the reference of a simulated
run (the plant from the log's first state, ``flmpc_ros.sim.simulation``) and reports its
tracking error beside the logged vehicle's own.

Writes to --out (default ``out/replay/<log name>``): ``metrics.json`` (``{log: {controller:
metrics}}``; the reproduce schema's keys where they apply: ``max_abs_torque_nm``,
``max_abs_rate_rad_s``, ``solver_failures``, ``step_time_ms``, ``rms_error_rad``, plus the
replay's own), ``replay.csv``, ``replay.png``, ``prediction_error.png`` and with
``--closed-loop`` ``closed_loop.png`` and ``closed_loop.csv``.

Exit codes: 0 done; 2 bad input (unknown controller, unreadable log, no attitude).
"""

import argparse
from collections import Counter
import json
from pathlib import Path
import sys

from flmpc_ros.core.config import CONTROLLER_NAMES, load_controller_settings, load_quadrotor_params
from flmpc_ros.core.model import QuadrotorPlant
from flmpc_ros.replay.logs import FlightLog, load_log, LogError
from flmpc_ros.sim.metrics import step_time_stats, wrap_angle
import numpy as np

AXES = ('roll', 'pitch', 'yaw')
STATE_AXES = ('phi', 'theta', 'psi', 'p', 'q', 'r')
STEP_SPACING = 0.75         # least spacing of replayed states, in control periods
BOUND_TOLERANCE = 1e-6      # relative: a value this close to its bound is at it
VIOLATION_TOLERANCE = 0.01  # relative: beyond the bound by more than this, as metrics counts
MEMORY_MODES = ('auto', 'seed', 'reset')
HOLD_PERIODS = 5.0          # a held setpoint or torque older than this many periods is stale


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='flmpc-replay',
        description='Run a controller open loop over a recorded flight (PX4 ULog or rosbag2 '
                    'bag) and compare it with what the vehicle did.')
    parser.add_argument('log', metavar='LOG', help='PX4 ULog (.ulg) or rosbag2 bag')
    parser.add_argument('--controller', default='flmpc', choices=CONTROLLER_NAMES,
                        help='controller to replay (default: flmpc)')
    parser.add_argument('--config', metavar='FILE',
                        help='controller parameter file (ROS 2 format), over config/flmpc.yaml')
    parser.add_argument('--quadrotor', metavar='FILE',
                        help='quadrotor parameter file, over config/quadrotor.yaml')
    parser.add_argument('--torque-max-nm', type=float, nargs='+', metavar='X',
                        help="the torque (N*m) that PX4's normalized torque setpoint 1 means, "
                             'one value or roll pitch yaw (default: torque_max of the '
                             'controller settings)')
    parser.add_argument('--state-topic', metavar='TOPIC',
                        help='bag: the sensor_msgs/Imu state topic (default: state/imu, '
                             'autopilot/imu or sim/true_imu)')
    parser.add_argument('--memory', choices=MEMORY_MODES, default='auto',
                        help='auto: seed each step with the applied torque where the log '
                             "has it, else reset; seed; reset: the controller's memory "
                             'before every step (default: auto)')
    parser.add_argument('--closed-loop', action='store_true',
                        help="also fly the log's attitude setpoints in simulation")
    parser.add_argument('--out', metavar='DIR', help='output directory '
                        '(default: out/replay/<log name>)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    return parser


def main(argv=None) -> int:
    """Run flmpc-replay; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:       # --help (0) or a usage error (2)
        return int(done.code or 0)
    try:
        settings = load_controller_settings(args.config,
                                            overrides={'controller_type': args.controller})
        quad = load_quadrotor_params(args.quadrotor)
        scale = torque_scale(args.torque_max_nm, settings['torque_max'])
        log = load_log(args.log, args.state_topic)
    except (LogError, ValueError, FileNotFoundError) as error:
        print(f'flmpc-replay: error: {error}', file=sys.stderr)
        return 2
    from flmpc_ros.core.controllers import make_controller
    controller = make_controller(args.controller, settings, quad)
    if args.memory == 'seed' and (log.torque is None or not hasattr(controller, 'seed')):
        print('flmpc-replay: error: --memory seed needs an applied torque in the log and an '
              f'MPC controller (log torque: {log.topics.get("torque", "none")})',
              file=sys.stderr)
        return 2
    result = replay_open_loop(log, controller, settings, quad, scale,
                              seed=args.memory != 'reset')
    closed = None
    if args.closed_loop:
        closed = replay_closed_loop(log, args.controller, settings, quad)
    out = Path(args.out) if args.out else Path('out/replay') / Path(args.log).stem
    out.mkdir(parents=True, exist_ok=True)
    lines = report_lines(log, args.controller, settings, result, closed, scale)
    write_outputs(out, log, args.controller, settings, result, closed, lines,
                  plots=not args.no_plots)
    print('\n'.join(lines))
    print(f'written to {out}/')
    return 0


def torque_scale(values, torque_max) -> np.ndarray:
    """Return the N*m per unit of normalized torque, per axis; ValueError if not > 0."""
    scale = np.asarray(torque_max if values is None else values, dtype=float).reshape(-1)
    if scale.size == 1:
        scale = np.repeat(scale, 3)
    if scale.size != 3 or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
        raise ValueError(f'--torque-max-nm needs 1 or 3 numbers > 0, got {values}')
    return scale


# ----- open loop ----------------------------------------------------------------------


def step_indices(t: np.ndarray, ts: float) -> np.ndarray:
    """Return the attitude samples to step at: each at least STEP_SPACING * ts after the last."""
    chosen, last = [], -np.inf
    for i, ti in enumerate(t):
        if ti - last >= STEP_SPACING * ts:
            chosen.append(i)
            last = ti
    return np.asarray(chosen, dtype=int)


def applied_torque_nm(log: FlightLog, scale) -> np.ndarray:
    """Return the log's torque stream in N*m (PX4's normalized one times ``scale``)."""
    return log.torque.values * scale if log.torque_normalized else log.torque.values


def replay_open_loop(log: FlightLog, controller, settings, quad, scale, seed=True) -> dict:
    """Step ``controller`` at the log's states; return the arrays and counts of the run."""
    ts = float(settings['ts'])
    attitude, skips = log.attitude, Counter()
    index = step_indices(attitude.t, ts)
    t = attitude.t[index]
    rate_gap = 2.0 * max(log.rates.median_period(), ts) + 1e-9
    rates = log.rates.interpolate(t, rate_gap)
    states = np.column_stack((attitude.values[index], rates))
    reference, reference_from = _references(log, t, attitude.values[index], ts)
    applied = applied_torque_nm(log, scale) if log.torque is not None else None
    torque_age = HOLD_PERIODS * max(log.torque.median_period(), ts) if applied is not None \
        else 0.0
    seeding = seed and applied is not None and hasattr(controller, 'seed')
    dropout_gap = max(DROPOUT_PERIODS * ts, 2.0 * attitude.median_period())
    n = len(t)
    torque, px4 = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    predicted_rates = np.full((n, 3), np.nan)
    step_time, qp_time = np.full(n, np.nan), np.full(n, np.nan)
    fallback, ok = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    statuses, refused = Counter(), []
    controller.reset()
    previous_t = -np.inf
    for k in range(n):
        if not np.all(np.isfinite(states[k])):
            skips['no body rates within reach of the attitude sample'] += 1
            controller.reset()
            previous_t = -np.inf
            continue
        if t[k] - previous_t > dropout_gap and np.isfinite(previous_t):
            skips['steps after a dropout (memory reset)'] += 1
            controller.reset()
        previous_t = t[k]
        if applied is not None:
            now = log.torque.latest_before(t[k], max_age=torque_age)
            if now >= 0:
                px4[k] = applied[now]
        if seeding:
            before = log.torque.latest_before(t[k], strict=True, max_age=torque_age)
            if before >= 0:
                controller.seed(states[k], applied[before])
            else:
                skips['steps without an applied torque to seed (memory reset)'] += 1
                controller.reset()
        else:
            controller.reset()
        try:
            torque[k], info = controller.step(states[k], reference[k])
        except ValueError as error:     # a state the controller refuses (guard mode 'fail')
            skips['states the controller refused'] += 1
            if len(refused) < 3:
                refused.append(f't = {t[k]:.3f} s: {error}')
            controller.reset()
            continue
        ok[k] = True
        step_time[k], qp_time[k] = info.step_time_s, info.qp_time_s
        fallback[k] = info.fallback_used
        predicted_rates[k] = info.predicted_rates
        statuses[info.status.split(' (')[0]] += 1
    return {
        't': t, 'state': states, 'reference': reference, 'reference_from': reference_from,
        'torque': torque, 'px4_torque': px4, 'predicted_rates': predicted_rates,
        'step_time_s': step_time, 'qp_time_s': qp_time, 'fallback': fallback, 'ok': ok,
        'statuses': statuses, 'skips': skips, 'refused': refused,
        'memory': ('seeded with the applied torque (PX4 torque setpoint x torque_max_nm)'
                   if seeding and log.torque_normalized else
                   "seeded with the applied torque (the bag's command/torque)" if seeding
                   else 'reset before every step' + (
                       ' (no applied torque in the log)' if applied is None else
                       ' (--memory reset)' if not seed else
                       f' ({type(controller).__name__} has no seed)')),
        'prediction': one_step_prediction(log, quad, scale),
    }


DROPOUT_PERIODS = 5.0       # a gap between replayed states longer than this resets memory


def _references(log: FlightLog, t, attitude, ts):
    """Return the reference at each step: the log's attitude setpoint held, else the attitude."""
    if log.attitude_setpoint is None or not len(log.attitude_setpoint):
        return attitude.copy(), 'the measured attitude (the log has no attitude setpoint)'
    age = HOLD_PERIODS * max(log.attitude_setpoint.median_period(), ts)
    index = log.attitude_setpoint.latest_before(t, max_age=age)
    reference = np.where((index >= 0)[:, None],
                         log.attitude_setpoint.values[np.clip(index, 0, None)], attitude)
    stale = int(np.count_nonzero(index < 0))
    source = log.topics.get('attitude_setpoint', 'attitude setpoint')
    return reference, (f'{source}' + (f' (the attitude where it was stale: {stale} steps)'
                                      if stale else ''))


def one_step_prediction(log: FlightLog, quad, scale) -> dict:
    """
    Integrate the model from each recorded state to the next one with the applied torque.

    The torque is held as logged (each sample from its stamp on) over the interval; the
    error is the prediction minus the next recorded state (angles wrapped), per axis.
    Intervals across a dropout, or without rates or torque, are left out (counted).
    """
    if log.torque is None:
        return {'available': False, 'reason': 'the log has no applied torque'}
    t = log.attitude.t
    rates = log.rates.interpolate(t, 2.0 * log.rates.median_period() + 1e-9)
    states = np.column_stack((log.attitude.values, rates))
    torque = applied_torque_nm(log, scale)
    gap_limit = 2.5 * log.attitude.median_period()
    plant = QuadrotorPlant(quad, max_substep=1e-3)
    errors, skipped = [], Counter()
    for i in range(len(t) - 1):
        dt = t[i + 1] - t[i]
        if dt > gap_limit:
            skipped['intervals across a dropout'] += 1
            continue
        if not (np.all(np.isfinite(states[i])) and np.all(np.isfinite(states[i + 1]))):
            skipped['intervals without rates'] += 1
            continue
        segments = _torque_segments(log.torque.t, torque, t[i], t[i + 1])
        if segments is None:
            skipped['intervals without a torque sample'] += 1
            continue
        plant.reset(states[i])
        for duration, value in segments:
            plant.step(value, duration)
        error = plant.state - states[i + 1]
        error[0:3] = wrap_angle(error[0:3])
        errors.append(error)
    errors = np.asarray(errors).reshape(-1, 6)
    return {'available': bool(len(errors)), 'errors': errors, 'skipped': skipped,
            'reason': '' if len(errors) else 'no interval with state, rates and torque',
            'median_interval_s': log.attitude.median_period()}


def _torque_segments(torque_t, torque, start, end):
    """Return [(duration, torque)] held over [start, end), or None without a sample before."""
    first = np.searchsorted(torque_t, start, side='right') - 1
    if first < 0:
        return None
    inside = np.flatnonzero((torque_t > start) & (torque_t < end))
    edges = np.concatenate(([start], torque_t[inside], [end]))
    values = [torque[first]] + [torque[i] for i in inside]
    return [(b - a, v) for a, b, v in zip(edges[:-1], edges[1:], values) if b - a > 0]


# ----- closed loop --------------------------------------------------------------------


def replay_closed_loop(log: FlightLog, controller_name: str, settings, quad) -> dict:
    """Fly the log's attitude setpoints in simulation; return the trace and both errors."""
    from flmpc_ros.core.controllers import make_controller
    from flmpc_ros.sim.scenario import Scenario, StepsReference
    from flmpc_ros.sim.simulation import run_closed_loop
    setpoint = log.attitude_setpoint
    if setpoint is None or len(setpoint) < 1:
        return {'available': False, 'reason': 'the log has no attitude setpoint'}
    start = log.attitude.t[0]
    times = tuple(float(v) for v in setpoint.t - start)
    first_state = np.concatenate((log.attitude.values[0], log.rates.interpolate(
        log.attitude.t[:1], np.inf)[0]))
    first_state = np.nan_to_num(first_state)
    references = tuple(StepsReference(times, tuple(float(v) for v in setpoint.values[:, i]),
                                      float(setpoint.values[0, i])) for i in range(3))
    scenario = Scenario(name=Path(log.source).stem, duration_s=max(log.duration_s,
                                                                   float(settings['ts'])),
                        initial_state=tuple(first_state), references=references,
                        controllers=(controller_name,), source=log.source)
    controller = make_controller(controller_name, settings, quad)
    trace = run_closed_loop(scenario, controller, quad, settings['ts'])
    simulated = trace.state[:, 0:3] - trace.reference
    simulated[:, 2] = wrap_angle(simulated[:, 2])
    logged_reference = scenario.reference_at(log.attitude.t - start)
    logged = log.attitude.values - logged_reference
    logged[:, 2] = wrap_angle(logged[:, 2])
    return {'available': True, 'trace': trace, 'scenario': scenario,
            'simulated_rms_rad': np.sqrt(np.mean(simulated ** 2, axis=0)),
            'logged_rms_rad': np.sqrt(np.mean(logged ** 2, axis=0)),
            'simulated_max_rad': np.max(np.abs(simulated), axis=0),
            'logged_max_rad': np.max(np.abs(logged), axis=0)}


# ----- report -------------------------------------------------------------------------


def _axes(values, pattern='{:.4g}', names=AXES) -> str:
    return ', '.join(f'{name} {pattern.format(v)}' for name, v in zip(names, values))


def summary(log: FlightLog, settings, result) -> dict:
    """Return the replay's figures (the metrics.json entry of this controller)."""
    ok, torque = result['ok'], result['torque']
    torque_max = np.asarray(settings['torque_max'], dtype=float)
    rate_max = np.asarray(settings['rate_max'], dtype=float)
    valid = torque[ok]
    at_torque_bound = np.abs(valid) >= torque_max * (1.0 - BOUND_TOLERANCE)
    at_rate_bound = np.abs(result['predicted_rates'][ok]) >= rate_max * (1.0 - BOUND_TOLERANCE)
    logged_rates = result['state'][ok, 3:6]
    both = ok & np.all(np.isfinite(result['px4_torque']), axis=1)
    difference = torque[both] - result['px4_torque'][both]
    figures = {
        'log': log.source, 'memory': result['memory'], 'reference': result['reference_from'],
        'steps': int(len(result['t'])), 'steps_run': int(np.count_nonzero(ok)),
        'skipped': dict(result['skips']),
        'steps_at_torque_bound': _counts(np.count_nonzero(at_torque_bound, axis=0)),
        'steps_at_rate_bound_predicted': _counts(np.count_nonzero(at_rate_bound, axis=0)),
        'logged_steps_beyond_rate_bound': _counts(
            np.count_nonzero(np.abs(logged_rates) > rate_max * (1.0 + VIOLATION_TOLERANCE),
                             axis=0)),
        'max_abs_torque_nm': _list(np.max(np.abs(valid), axis=0) if len(valid) else [None] * 3),
        'max_abs_rate_rad_s': _list(np.max(np.abs(logged_rates), axis=0)
                                    if len(logged_rates) else [None] * 3),
        'solver_failures': int(np.count_nonzero(result['fallback'])),
        'statuses': dict(result['statuses']),
        'step_time_ms': step_time_stats(result['step_time_s'][ok]),
        'qp_time_ms': step_time_stats(result['qp_time_s'][ok]),
        'torque_vs_logged': {
            'steps': int(np.count_nonzero(both)),
            'rms_difference_nm': _per_axis(np.sqrt(np.mean(difference ** 2, axis=0))
                                           if len(difference) else [None] * 3),
            'mean_controller_nm': _per_axis(np.mean(torque[both], axis=0)
                                            if np.any(both) else [None] * 3),
            'mean_logged_nm': _per_axis(np.mean(result['px4_torque'][both], axis=0)
                                        if np.any(both) else [None] * 3)},
        'rms_error_rad': _per_axis(np.sqrt(np.mean(_tracking(result)[ok] ** 2, axis=0))
                                   if np.any(ok) else [None] * 3),
        'log_issues': dict(log.issues.counts),
    }
    prediction = result['prediction']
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
    error = result['state'][:, 0:3] - result['reference']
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
    result['figures'] = figures
    lines = [f'flmpc-replay {log.source} ({log.kind}, {log.duration_s:.2f} s), '
             f'controller {controller_name}, Ts {float(settings["ts"]) * 1e3:g} ms']
    lines.append('  read: ' + ', '.join(f'{k} <- {v}' for k, v in log.topics.items()))
    lines.append(f'  samples: attitude {len(log.attitude)} (median period '
                 f'{log.attitude.median_period() * 1e3:.1f} ms), rates {len(log.rates)}, '
                 f'attitude setpoint {_count(log.attitude_setpoint)}, rate setpoint '
                 f'{_count(log.rate_setpoint)}, torque {_count(log.torque)}')
    issues = log.issues.lines()
    lines.append('  log issues: ' + ('; '.join(issues) if issues else 'none'))
    lines.append(f'  memory: {result["memory"]}')
    lines.append(f'  reference: {result["reference_from"]}')
    if log.torque_normalized and log.torque is not None:
        lines.append(f'  PX4 torque scaled by torque_max_nm {_axes(scale, "{:g}")}')
    lines.append(f'  steps: {figures["steps_run"]} run of {figures["steps"]}' + (
        ' (skipped: ' + ', '.join(f'{k} {v}' for k, v in figures['skipped'].items()) + ')'
        if figures['skipped'] else ''))
    for text in result['refused']:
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
    figures = dict(result['figures'])
    if closed is not None and closed['available']:
        figures['closed_loop'] = {
            'simulated_rms_error_rad': _per_axis(closed['simulated_rms_rad']),
            'logged_rms_error_rad': _per_axis(closed['logged_rms_rad'])}
    (out / 'report.txt').write_text('\n'.join(lines) + '\n')
    (out / 'metrics.json').write_text(json.dumps({name: {controller_name: figures}},
                                                 indent=2) + '\n')
    columns = ('t', 'phi', 'theta', 'psi', 'p', 'q', 'r', 'phi_ref', 'theta_ref', 'psi_ref',
               'U1', 'U2', 'U3', 'U1_logged', 'U2_logged', 'U3_logged')
    table = np.column_stack((result['t'], result['state'], result['reference'],
                             result['torque'], result['px4_torque']))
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
    t = result['t']
    figure, axes = plt.subplots(4, 3, figsize=(14, 11), sharex=True)
    for i, axis in enumerate(AXES):
        axes[0, i].plot(t, np.degrees(result['state'][:, i]), label='logged')
        axes[0, i].plot(t, np.degrees(result['reference'][:, i]), '--', label='setpoint')
        axes[0, i].set_title(f'{axis} (deg)')
        axes[1, i].plot(t, np.degrees(result['state'][:, 3 + i]), label='logged rate')
        axes[1, i].set_title(f'{STATE_AXES[3 + i]} (deg/s)')
        axes[2, i].plot(t, result['torque'][:, i], label=controller_name)
        axes[2, i].plot(t, result['px4_torque'][:, i], label='logged (applied)')
        bound = float(np.asarray(settings['torque_max'], dtype=float)[i])
        if np.nanmax(np.abs(np.r_[result['torque'][:, i], result['px4_torque'][:, i], 0.0])) \
                > 0.2 * bound:   # the bounds only where they do not flatten the curves
            axes[2, i].axhline(bound, color='grey', lw=0.5)
            axes[2, i].axhline(-bound, color='grey', lw=0.5)
        axes[2, i].set_title(f'U{i + 1} (N*m)')
    axes[0, 0].legend(fontsize=8)
    axes[2, 0].legend(fontsize=8)
    axes[3, 0].plot(t, 1e3 * result['step_time_s'], '.', ms=2)
    axes[3, 0].set_title('step time (ms)')
    axes[3, 1].plot(t, result['fallback'].astype(int), '.', ms=2)
    axes[3, 1].set_title('solver fallback (1 = yes)')
    axes[3, 2].plot(t, np.degrees(_tracking(result)))
    axes[3, 2].set_title('logged attitude - setpoint (deg)')
    for a in axes[3]:
        a.set_xlabel('t (s)')
    figure.suptitle(f'{Path(log.source).name}: {controller_name} open loop, '
                    f'memory {result["memory"]}', fontsize=9)
    figure.tight_layout()
    figure.savefig(out / 'replay.png', dpi=90)
    plt.close(figure)
    prediction = result['prediction']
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


if __name__ == '__main__':
    sys.exit(main())
