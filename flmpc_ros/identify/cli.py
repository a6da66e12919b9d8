"""
flmpc-identify LOG: fit the autopilot's rate loop per axis and write flmpc_rate's parameters.

The log holds the rate setpoint the autopilot flew and the body rates it measured
(docs/autopilot_controller.md, "Identification"):

- a PX4 ULog (.ulg, read with pyulog): ``vehicle_rates_setpoint`` (roll, pitch, yaw) against
  ``vehicle_angular_velocity`` (xyz), both FRD;
- a ROS 2 bag (a directory or .mcap/.db3, read with the project's bag reader): the
  controller's ``controller/rate_target`` against ``autopilot/imu`` (or ``state/imu``),
  both FLU, turned to FRD by flmpc_ros.ros.frames;
- an .npz with arrays ``t_setpoint``, ``setpoint`` (N, 3), ``t_rate``, ``rate`` (M, 3), FRD.

Each axis is fitted by ``flmpc_ros.core.rate_loop.fit_axis`` (dead time and two lags); an
axis whose setpoint never moves keeps the shipped value and is reported as such. The output
is a parameter file (``--out``, YAML, /** like config/flmpc.yaml) with rate_loop_tau_s,
rate_loop_tau2_s, rate_loop_delay_s and rate_loop_uncertainty, and the fit quality as
comments; the same figures are printed. It also holds ``rate_margin``: the back-off of the
rate bounds that the loop's peak gain G asks for, omega_max (1 - 1/G) per axis
(``flmpc_ros.core.rate_loop.axis_peak_gain``; the two lags cannot overshoot, the loop can).

Usage: ``flmpc-identify LOG [--out rate_loop.yaml] [--start S] [--end S]``.
"""

import argparse
from pathlib import Path
import sys

from flmpc_ros.core.config import load_controller_settings
from flmpc_ros.core.rate_loop import (
    fit_rate_loop, margin_for_peak_gain, MODEL_UNCERTAINTY_FLOOR, peak_gains)
import numpy as np

AXES = ('roll', 'pitch', 'yaw')
# a fit that leaves more than half the rate's spread unexplained is no model of the loop
# (e.g. a log flown on torque setpoints, the rate loop bypassed)
MAX_NRMSE = 0.5


def read_ulog(path):
    """Return (t_sp, setpoint, t_rate, rate) of a PX4 ULog, times in s, FRD."""
    from pyulog import ULog
    log = ULog(str(path), ['vehicle_rates_setpoint', 'vehicle_angular_velocity'])
    data = {d.name: d.data for d in log.data_list if d.multi_id == 0}
    missing = [name for name in ('vehicle_rates_setpoint', 'vehicle_angular_velocity')
               if name not in data]
    if missing:
        raise ValueError(f'{path}: no {", ".join(missing)} in the log')
    sp, rate = data['vehicle_rates_setpoint'], data['vehicle_angular_velocity']
    t_rate = rate.get('timestamp_sample', rate['timestamp'])
    return (sp['timestamp'] * 1e-6, np.column_stack([sp['roll'], sp['pitch'], sp['yaw']]),
            t_rate * 1e-6, np.column_stack([rate[f'xyz[{i}]'] for i in range(3)]))


def read_bag(path):
    """Return (t_sp, setpoint, t_rate, rate) of a ROS 2 bag, times in s, FRD."""
    from flmpc_ros.ros import bag, frames, topics
    wanted = (bag.absolute(topics.RATE_TARGET), bag.absolute(topics.AUTOPILOT_IMU),
              bag.absolute(topics.STATE_IMU))
    series = {name: ([], []) for name in wanted}
    for topic, time_ns, msg in bag.read_messages(path, wanted):
        vector = msg.vector if topic == wanted[0] else msg.angular_velocity
        times, values = series[topic]
        times.append(time_ns * 1e-9)
        values.append(frames.body_flu_to_frd([vector.x, vector.y, vector.z]))
    rates = series[wanted[1]] if series[wanted[1]][0] else series[wanted[2]]
    if not series[wanted[0]][0] or not rates[0]:
        raise ValueError(f'{path}: needs {topics.RATE_TARGET} and {topics.AUTOPILOT_IMU} '
                         f'(or {topics.STATE_IMU})')
    return (np.array(series[wanted[0]][0]), np.array(series[wanted[0]][1]),
            np.array(rates[0]), np.array(rates[1]))


def read_npz(path):
    """Return (t_sp, setpoint, t_rate, rate) of an .npz log."""
    with np.load(path) as data:
        return (data['t_setpoint'], data['setpoint'].reshape(-1, 3), data['t_rate'],
                data['rate'].reshape(-1, 3))


def read_log(path):
    """Read a log by its kind (ULog, npz or bag)."""
    path = Path(path)
    if path.suffix == '.ulg':
        return read_ulog(path)
    if path.suffix == '.npz':
        return read_npz(path)
    return read_bag(path)


def identify(t_sp, setpoint, t_rate, rate, start=None, end=None):
    """Return the per-axis fits (AxisFit or None) and peak gains, the log cut to [start, end] s."""
    origin = min(t_sp[0], t_rate[0])
    t_sp, t_rate = np.asarray(t_sp) - origin, np.asarray(t_rate) - origin
    keep_sp = np.ones(len(t_sp), bool) if start is None else t_sp >= start
    keep_rate = np.ones(len(t_rate), bool) if start is None else t_rate >= start
    if end is not None:
        keep_sp &= t_sp <= end
        keep_rate &= t_rate <= end
    cut = (t_sp[keep_sp], np.asarray(setpoint)[keep_sp], t_rate[keep_rate],
           np.asarray(rate)[keep_rate])
    fits = fit_rate_loop(*cut)
    return fits, peak_gains(*cut, fits)


def parameter_text(fits, gains, source: str, settings=None) -> str:
    """Return the parameter file: the fitted values (the shipped ones where no fit)."""
    settings = settings if settings is not None else load_controller_settings()
    values = {key: [float(v) for v in settings[key]]
              for key in ('rate_loop_tau_s', 'rate_loop_tau2_s', 'rate_loop_delay_s',
                          'rate_margin')}
    margins = margin_for_peak_gain([1.0 if g is None else g for g in gains],
                                   settings['rate_min'], settings['rate_max'])
    lines = [f'# flmpc-identify {source}', '# per axis: 63 % time, normalized RMS error, '
             'relative std of the 63 % time, samples']
    uncertainty = []
    for axis, fit in enumerate(fits):
        if fit is None or fit.nrmse > MAX_NRMSE:
            why = 'the setpoint does not move' if fit is None else \
                f'the model does not explain the rate (nrmse {fit.nrmse:.2f} > {MAX_NRMSE})'
            lines.append(f'# {AXES[axis]}: no usable fit ({why}); shipped value kept')
            uncertainty.append(float(settings['rate_loop_uncertainty']))
            continue
        values['rate_loop_tau_s'][axis] = round(fit.tau1_s, 5)
        values['rate_loop_tau2_s'][axis] = round(fit.tau2_s, 5)
        values['rate_loop_delay_s'][axis] = round(fit.delay_s, 5)
        uncertainty.append(max(fit.relative_uncertainty(), MODEL_UNCERTAINTY_FLOOR))
        lines.append(f'# {AXES[axis]}: t63 {fit.time_to_63_s:.4f} s, nrmse {fit.nrmse:.3f}, '
                     f'std {fit.relative_uncertainty():.3f}, {fit.samples} samples')
        if gains[axis] is not None:
            values['rate_margin'][axis] = round(float(margins[axis]), 4)
            lines.append(f'# {AXES[axis]}: peak gain {gains[axis]:.3f}: rate_margin '
                         f'{margins[axis]:.4f} rad/s')
    lines += ['/**:', '  ros__parameters:']
    for key, value in values.items():
        lines.append(f'    {key}: [{", ".join(repr(v) for v in value)}]')
    lines.append(f'    rate_loop_uncertainty: {round(max(uncertainty), 4)!r}')
    return '\n'.join(lines) + '\n'


def build_parser():
    parser = argparse.ArgumentParser(prog='flmpc-identify', description=__doc__.split('\n')[1])
    parser.add_argument('log', help='a PX4 ULog (.ulg), a ROS 2 bag, or an .npz')
    parser.add_argument('--out', default='rate_loop.yaml', help='the parameter file written')
    parser.add_argument('--start', type=float, default=None, help='s from the log start')
    parser.add_argument('--end', type=float, default=None, help='s from the log start')
    return parser


def main(argv=None) -> int:
    """Fit the log, print the fit, write the parameter file."""
    args = build_parser().parse_args(argv)
    try:
        log = read_log(args.log)
    except (OSError, ValueError, KeyError) as error:
        print(f'flmpc-identify: {error}', file=sys.stderr)
        return 2
    fits, gains = identify(*log, start=args.start, end=args.end)
    text = parameter_text(fits, gains, Path(args.log).name)
    Path(args.out).write_text(text)
    print(text, end='')
    return 0 if any(fit is not None and fit.nrmse <= MAX_NRMSE for fit in fits) else 1


if __name__ == '__main__':
    sys.exit(main())
