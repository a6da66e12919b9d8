"""
flmpc-bench envelope: recovery from random attitudes and spins, per controller.

Usage: ``flmpc-bench envelope [--quick] [--attitudes N] [--rates R ...]
[--controllers NAME ...] [--seed S] [--out DIR]``.

Each cell is one controller and one initial rate magnitude R: N attitudes uniform on
SO(3) (``Rotation.random``, inverted ones included) with initial body rates uniform in
the ball of radius R, reference 0. Torque controllers fly ``QuadrotorPlant`` at 1 kHz,
the torque held over each Ts; flmpc_rate flies the in-process autopilot vehicle
(``AutopilotVehicle``, the PX4 rate PID on the same plant) through ``run_autopilot_loop``,
and its rate targets are checked against the rate bounds.

A run has recovered when the rotation to the reference is below 0.02 rad and |omega|
below 0.05 rad/s from some time to the end of the run; that time is its recovery time.
The bound it is held to: the time to stop the spin at full torque, |I omega_0| / U_max,
plus a half turn at the rate bound, pi / omega_max, plus 1.5 s. Per cell: the recovered
fraction, the median and worst recovery time, the runs within their bound, the peak
|torque| (flmpc_rate: the peak |rate target|) and the supervisor's recovery entries.
"""

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import sys

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.model import QuadrotorPlant, rotation_to_euler
import numpy as np
from scipy.spatial.transform import Rotation

CONTROLLERS = ('flmpc', 'lmpc', 'ampc', 'cascaded', 'flmpc_rate')
RATES = (0.0, 20.0, 50.0, 100.0, 200.0)  # rad/s
ATTITUDES = 10
ANGLE_TOLERANCE_RAD = 0.02
RATE_TOLERANCE_RAD_S = 0.05
BOUND_MARGIN_S = 1.5
RUN_MARGIN_S = 2.0  # a run lasts the largest bound of its cell plus this
PLANT_RATE_HZ = 1000.0


@dataclass
class Run:
    """One run: what it started from and how it ended."""

    x0: np.ndarray
    recovered: bool
    recovery_time_s: float   # nan when not recovered
    bound_s: float
    peak_output: float       # |torque| N*m, or |rate target| rad/s for flmpc_rate
    outputs_finite: bool
    outputs_within_bounds: bool
    recovery_entries: int


def initial_states(count: int, rate_radius: float, seed: int) -> np.ndarray:
    """Return (count, 6) states: attitudes uniform on SO(3), rates uniform in a ball."""
    rotations = Rotation.random(count, random_state=seed)
    rng = np.random.default_rng(seed + 1)
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    radii = rate_radius * rng.random(count) ** (1.0 / 3.0)
    states = np.empty((count, 6))
    for i, rotation in enumerate(rotations):
        states[i, 0:3] = rotation_to_euler(rotation)
    states[:, 3:6] = directions * radii[:, None]
    return states


def bound_time_s(x0, quad, settings) -> float:
    """Return |I omega_0| / U_max + pi / omega_max + 1.5 s for a run from x0."""
    momentum = float(np.linalg.norm(quad.inertia * np.asarray(x0[3:6], dtype=float)))
    torque = float(np.min(np.minimum(-settings['torque_min'], settings['torque_max'])))
    rate = float(np.min(np.minimum(-settings['rate_min'], settings['rate_max'])))
    return momentum / torque + math.pi / rate + BOUND_MARGIN_S


def recovery_time(t, states, reference) -> float:
    """
    Return the time from which the run stays recovered to its end (nan if it is not at the end).

    Recovered: rotation to the reference < 0.02 rad and |omega| < 0.05 rad/s.
    """
    states = np.asarray(states, dtype=float)
    attitude = Rotation.from_euler('ZYX', states[:, [2, 1, 0]])
    target = Rotation.from_euler('ZYX', np.asarray(reference, dtype=float)[[2, 1, 0]])
    error = (target.inv() * attitude).magnitude()
    inside = (error < ANGLE_TOLERANCE_RAD) & \
        (np.linalg.norm(states[:, 3:6], axis=1) < RATE_TOLERANCE_RAD_S)
    if not inside[-1]:
        return math.nan
    outside = np.flatnonzero(~inside)
    return float(t[0]) if outside.size == 0 else float(t[outside[-1] + 1])


def fly_torque_controller(name, settings, quad, x0, duration_s):
    """Fly a torque controller from x0 to the reference 0; return (t, states, torques, entries)."""
    controller = make_controller(name, settings, quad)
    ts = settings['ts']
    per_step = int(round(PLANT_RATE_HZ * ts))
    dt = ts / per_step
    plant = QuadrotorPlant(quad, x0, max_substep=dt)
    steps = int(math.ceil(duration_s / ts - 1e-9))
    reference = np.zeros(3)
    states, torques = np.empty((steps + 1, 6)), np.empty((steps, 3))
    states[0] = plant.state
    entries = 0
    for k in range(steps):
        torque, info = controller.step(states[k], reference)
        torques[k] = torque
        entries = info.recovery_entries
        plant.step_many(torque, dt, per_step)
        states[k + 1] = plant.state
    return np.arange(steps + 1) * ts, states, torques, entries


def fly_rate_controller(settings, quad, x0, duration_s):
    """Fly flmpc_rate on the autopilot vehicle (PX4 rate PID): t, states, targets, entries."""
    from flmpc_ros.sim.autopilot import AutopilotVehicle, run_autopilot_loop
    controller = make_controller('flmpc_rate', settings, quad)
    vehicle = AutopilotVehicle('px4_pid', quad=quad, x0=x0, rate_max=settings['rate_max'],
                               settings=settings)
    result = run_autopilot_loop(controller, vehicle, np.zeros(3), duration_s, ts=settings['ts'])
    per_step = max(1, int(round(settings['ts'] * PLANT_RATE_HZ)))
    return (result.t[::per_step], result.state[::per_step], result.rate_command,
            getattr(controller, 'entries', 0))


def run_cell(name, settings, quad, starts, duration_s=None):
    """Fly ``name`` from every start; return the runs."""
    bounds = [bound_time_s(x0, quad, settings) for x0 in starts]
    duration_s = max(bounds) + RUN_MARGIN_S if duration_s is None else duration_s
    if name == 'flmpc_rate':
        low, high = settings['rate_min'], settings['rate_max']
    else:
        low, high = settings['torque_min'], settings['torque_max']
    runs = []
    for x0, bound in zip(starts, bounds):
        if name == 'flmpc_rate':
            t, states, outputs, entries = fly_rate_controller(settings, quad, x0, duration_s)
        else:
            t, states, outputs, entries = fly_torque_controller(name, settings, quad, x0,
                                                                duration_s)
        finite = bool(np.all(np.isfinite(outputs)) and np.all(np.isfinite(states)))
        within = bool(np.all(outputs >= low - 1e-9) and np.all(outputs <= high + 1e-9))
        time_s = recovery_time(t, states, np.zeros(3)) if finite else math.nan
        runs.append(Run(x0=np.asarray(x0), recovered=not math.isnan(time_s),
                        recovery_time_s=time_s, bound_s=bound,
                        peak_output=float(np.max(np.abs(outputs))) if outputs.size else 0.0,
                        outputs_finite=finite, outputs_within_bounds=within,
                        recovery_entries=int(entries)))
    return runs


def summarize(runs) -> dict:
    """Return a cell's figures."""
    times = [run.recovery_time_s for run in runs if run.recovered]
    return {
        'runs': len(runs),
        'recovered': sum(run.recovered for run in runs),
        'recovered_fraction': sum(run.recovered for run in runs) / max(len(runs), 1),
        'within_bound': sum(run.recovered and run.recovery_time_s <= run.bound_s
                            for run in runs),
        'median_s': float(np.median(times)) if times else None,
        'worst_s': float(np.max(times)) if times else None,
        'worst_bound_s': max(run.bound_s for run in runs),
        'peak_output': max(run.peak_output for run in runs),
        'outputs_within_bounds': all(run.outputs_within_bounds for run in runs),
        'outputs_finite': all(run.outputs_finite for run in runs),
        'recovery_entries': sum(run.recovery_entries for run in runs),
    }


def build_parser():
    parser = argparse.ArgumentParser(prog='flmpc-bench envelope',
                                     description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true',
                        help='2 attitudes, rates 0 and 200 rad/s: proves the bench works (CI)')
    parser.add_argument('--attitudes', type=int, default=ATTITUDES,
                        help='random attitudes per cell (default %(default)s)')
    parser.add_argument('--rates', type=float, nargs='+', default=list(RATES),
                        help='initial rate magnitudes R, rad/s (default %(default)s)')
    parser.add_argument('--controllers', nargs='+', default=list(CONTROLLERS),
                        choices=CONTROLLERS, help='controllers to fly (default: all)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the attitudes and rates')
    parser.add_argument('--out', default='out/bench', help='directory for envelope.json')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.attitudes < 1 or any(not math.isfinite(r) or r < 0.0 for r in args.rates):
        print('flmpc-bench envelope: --attitudes must be >= 1 and --rates finite >= 0',
              file=sys.stderr)
        return 2
    count, rates = (2, [0.0, 200.0]) if args.quick else (args.attitudes, args.rates)
    quad = load_quadrotor_params()
    report = {'quick': args.quick, 'seed': args.seed, 'attitudes': count, 'cells': []}
    for name in args.controllers:
        settings = load_controller_settings(overrides={'controller_type': name})
        for index, radius in enumerate(rates):
            print(f'[envelope] {name} R = {radius:g} rad/s', file=sys.stderr, flush=True)
            starts = initial_states(count, radius, args.seed + 1000 * index)
            cell = summarize(run_cell(name, settings, quad, starts))
            report['cells'].append({'controller': name, 'rate_radius': radius, **cell})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'envelope.json').write_text(json.dumps(report, indent=2))
    print(format_report(report))
    return 0


def format_report(report) -> str:
    """Format the envelope table (Markdown)."""
    lines = [f"recovery envelope: {report['attitudes']} attitudes uniform on SO(3) per cell, "
             f"rates uniform in a ball of radius R, seed {report['seed']}",
             '| controller | R (rad/s) | recovered | within bound | median (s) | worst (s) '
             '| worst bound (s) | peak output | entries |',
             '|---|---|---|---|---|---|---|---|---|']

    def seconds(value):
        return '-' if value is None else f'{value:.2f}'
    for cell in report['cells']:
        unit = 'rad/s' if cell['controller'] == 'flmpc_rate' else 'N*m'
        lines.append(
            f"| {cell['controller']} | {cell['rate_radius']:g} | "
            f"{cell['recovered']} / {cell['runs']} | {cell['within_bound']} / {cell['runs']} | "
            f"{seconds(cell['median_s'])} | {seconds(cell['worst_s'])} | "
            f"{cell['worst_bound_s']:.2f} | {cell['peak_output']:.2f} {unit} | "
            f"{cell['recovery_entries']} |")
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
