"""
flmpc-bench autopilot: the in-process matrix of issue 14, old scheme and new side by side.

A controller flies ``AutopilotVehicle`` through two ``DelayLine``s (flmpc_ros.sim.autopilot):
the vehicle's state goes down at the telemetry rate, the body-rate target goes up every
Ts. Cells: rate loop {ideal, first order tau 10/30/60 ms, px4_pid} x one-way latency
{0, 20, 50, 100 ms; +-10 ms jitter where > 0} x telemetry rate x scenario:

- ``issue``: the steps of issue 14 (roll -0.25, pitch -0.2, yaw 0.5 rad, NED) from hover;
- ``case2``: paper case 2 (config/scenarios/case2.yaml), the lockstep reference times;
- ``yaw_wrap``: a yaw step through +-pi (2.6 -> -2.6 rad, the short way round).

Two schemes per cell: ``new`` = ``flmpc_rate`` (its default tau, ``rate_margin`` =
``AUTOPILOT_RATE_MARGIN``; the link delay set to the true mean latency, as a bridge
measures it), ``old`` = the torque-level ``flmpc`` with config/flmpc.yaml as it is,
whose next-step ``predicted_rates`` are sent. Per cell: settling per axis
(flmpc_ros.sim.metrics), overshoot, max |omega| / omega_max, the final error, whether
it diverged, and the controller's process time per step.

Usage: ``flmpc-bench autopilot [--quick] [--telemetry 50 ...] [--rate-margin 0.15]
[--no-old] [--out DIR]``.
"""

import argparse
from dataclasses import dataclass
import itertools
import json
import math
from pathlib import Path
import sys

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.ros import wiring
from flmpc_ros.sim.autopilot import AutopilotVehicle, DelayLine, run_autopilot_loop
from flmpc_ros.sim.metrics import (
    AXES, CONVERGED_BAND_RAD, limit_cycle_metrics, step_response, wrap_angle)
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
import numpy as np

RATE_LOOP_CELLS = (('ideal', 0.0), ('first_order', 0.01), ('first_order', 0.03),
                   ('first_order', 0.06), ('px4_pid', 0.0))
LATENCIES_S = (0.0, 0.02, 0.05, 0.1)
JITTER_S = 0.01
TELEMETRY_HZ = (25.0, 50.0, 100.0, 250.0)
SCENARIOS = ('issue', 'case2', 'yaw_wrap')
DURATION_S = 5.0
FINAL_BAND_RAD = CONVERGED_BAND_RAD  # acceptance: every run ends this close to the setpoint
DIVERGED_RAD = 0.1          # a run that ends further off than this has diverged
RATE_TOLERANCE = 0.01       # acceptance: no sample more than 1 % over the rate bound
# case 2 in lockstep, torque-level FLMPC (README, the result table); acceptance: 1.5 x these
LOCKSTEP_SETTLING_S = (0.67, 0.88, 2.42)
# the new scheme's settings beside config/flmpc.yaml: the rate bounds backed off by 10 %,
# room for a rate loop that overshoots its own setpoint (px4_pid's integrator)
# the back-off the SITL wiring gives flmpc_rate (rad/s, one per axis; they are equal)
AUTOPILOT_RATE_MARGIN = wiring.AUTOPILOT_RATE_MARGIN[0]


def autopilot_settings(rate_margin: float = AUTOPILOT_RATE_MARGIN, settings=None):
    """Return the controller settings the new scheme runs with in the matrix."""
    settings = settings if settings is not None else load_controller_settings()
    return settings.replace(rate_margin=[float(rate_margin)] * 3)


@dataclass(frozen=True)
class Cell:
    """One cell of the matrix."""

    rate_loop: str
    tau_s: float
    latency_s: float
    telemetry_hz: float
    scenario: str

    @property
    def label(self) -> str:
        loop = self.rate_loop if self.rate_loop != 'first_order' else \
            f'tau {1e3 * self.tau_s:.0f} ms'
        return (f'{self.scenario:8s} {loop:12s} {1e3 * self.latency_s:3.0f} ms '
                f'{self.telemetry_hz:3.0f} Hz')


def scenario_setpoint(name: str):
    """Return (initial state, setpoint) of a matrix scenario."""
    if name == 'issue':
        return np.zeros(6), np.array([-0.25, -0.2, 0.5])
    if name == 'case2':
        scenario = load_scenario(builtin_scenario_path('case2'))
        return np.array(scenario.initial_state), scenario.reference_at(scenario.duration_s)
    if name == 'yaw_wrap':
        return np.array([0.0, 0.0, 2.6, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, -2.6])
    raise ValueError(f'unknown matrix scenario {name!r}; expected one of {SCENARIOS}')


def cells(telemetry_hz=TELEMETRY_HZ, scenarios=SCENARIOS, rate_loops=RATE_LOOP_CELLS,
          latencies=LATENCIES_S) -> list:
    """Return every cell of the matrix, in a fixed order."""
    return [Cell(loop, tau, latency, rate, scenario) for scenario, (loop, tau), latency, rate
            in itertools.product(scenarios, rate_loops, latencies, telemetry_hz)]


def cell_seed(cell: Cell) -> int:
    """Return a fixed seed per cell (the jitter of both links)."""
    text = f'{cell.rate_loop}/{cell.tau_s}/{cell.latency_s}/{cell.telemetry_hz}/{cell.scenario}'
    return sum((i + 1) * ord(c) for i, c in enumerate(text))


def run_cell(cell: Cell, scheme: str = 'new', settings=None, quad=None,
             duration_s: float = DURATION_S) -> dict:
    """
    Run one cell with one scheme ('new': flmpc_rate, 'old': flmpc) and measure it.

    ``settings``: the controller's (default: config/flmpc.yaml for 'old', with
    ``autopilot_settings`` for 'new'); the vehicle's PID and bounds come from them too.
    """
    if settings is None:
        settings = autopilot_settings() if scheme == 'new' else load_controller_settings()
    quad = quad if quad is not None else load_quadrotor_params()
    name = {'new': 'flmpc_rate', 'old': 'flmpc'}[scheme]
    controller = make_controller(name, settings, quad)
    x0, setpoint = scenario_setpoint(cell.scenario)
    rate_max = settings['rate_max']
    vehicle = AutopilotVehicle(cell.rate_loop, tau_s=cell.tau_s or 0.03, quad=quad, x0=x0,
                               rate_max=rate_max, settings=settings)
    jitter = JITTER_S if cell.latency_s > 0.0 else 0.0
    seed = cell_seed(cell)
    downlink = DelayLine(cell.latency_s, jitter, seed=seed)
    uplink = DelayLine(cell.latency_s, jitter, seed=seed + 1)
    result = run_autopilot_loop(controller, vehicle, setpoint, duration_s,
                                ts=settings['ts'], telemetry_hz=cell.telemetry_hz,
                                downlink=downlink, uplink=uplink,
                                link_delay_s=cell.latency_s)
    return measure(result, x0, setpoint, rate_max) | {
        'cpu_ms_per_step': 1e3 * result.cpu_per_step_s, 'fallbacks': result.fallbacks}


def measure(result, x0, setpoint, rate_max) -> dict:
    """Return settling, overshoot, rate peak, final error and divergence of one run."""
    error = result.state[:, 0:3] - setpoint
    error[:, 2] = wrap_angle(error[:, 2])
    finite = bool(np.all(np.isfinite(result.state)))
    settling, overshoot = {}, {}
    for axis, name in enumerate(AXES):
        start, target = float(x0[axis]), float(setpoint[axis])
        response = step_response(result.t, error[:, axis], [(0.0, start, target)], axis == 2)
        settling[name], overshoot[name] = response['settling_time_s'], response['overshoot_pct']
    rates = np.abs(result.state[:, 3:6])
    final = float(np.max(np.abs(error[-1]))) if finite else math.inf
    cycle = limit_cycle_metrics(result.t, error)
    return {
        'settling_s': settling, 'overshoot_pct': overshoot,
        'max_rate_ratio': float(np.max(rates / rate_max)) if finite else math.inf,
        'rate_violations': int(np.count_nonzero(np.any(
            rates > rate_max * (1.0 + RATE_TOLERANCE), axis=1))) if finite else -1,
        'final_error_rad': final, 'diverged': (not finite) or final > DIVERGED_RAD,
        'crossings': cycle['crossings'],
        'peak_to_peak_last_s_rad': cycle['peak_to_peak_last_s_rad'],
        'converged': finite and cycle['converged'],
    }


def settling_target(cell: Cell):
    """Return the settling bound per axis of a cell (None where the issue sets none)."""
    if cell.scenario == 'case2' and cell.tau_s <= 0.03 and cell.latency_s <= 0.05 \
            and cell.rate_loop != 'px4_pid':
        return tuple(1.5 * t for t in LOCKSTEP_SETTLING_S)
    return None


def acceptance_failures(cell: Cell, row: dict) -> list:
    """Return what in this new-scheme row breaks the acceptance of issue 14 (empty: none)."""
    failures = []
    if not row['converged']:
        failures.append(f"ends {row['final_error_rad']:.4f} rad off")
    if row['rate_violations']:
        failures.append(f"{row['rate_violations']} samples > 1 % over the rate bound")
    bound = settling_target(cell)
    if bound is not None:
        for axis, limit in zip(AXES, bound):
            value = row['settling_s'][axis]
            if value is None or value > limit:
                failures.append(f'{axis} settles in {value} s > {limit:.2f} s')
    return failures


def _format_settling(row) -> str:
    return '/'.join('  -  ' if row['settling_s'][a] is None else f"{row['settling_s'][a]:5.2f}"
                    for a in AXES)


def format_row(cell: Cell, new: dict, old=None) -> str:
    """Return one line of the table: the new scheme, then the old one."""
    def part(row):
        overshoot = max((v or 0.0) for v in row['overshoot_pct'].values())
        state = 'DIVERGED' if row['diverged'] else ('ok' if row['converged'] else 'off')
        return (f"{_format_settling(row)} {overshoot:5.1f}% {row['max_rate_ratio']:5.2f} "
                f"{row['final_error_rad']:7.4f} {state:8s} {row['cpu_ms_per_step']:5.2f}")
    text = f'{cell.label} | {part(new)}'
    if old is not None:
        text += f' | {part(old)}'
    return text


HEADER = ('scenario rate loop   latency tel | new: settling r/p/y s, overshoot, '
          'max|w|/wmax, final rad, state, cpu ms | old: the same')


def build_parser():
    parser = argparse.ArgumentParser(prog='flmpc-bench autopilot',
                                     description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true', help='2 cells only (CI)')
    parser.add_argument('--telemetry', type=float, nargs='+', default=list(TELEMETRY_HZ),
                        help='telemetry rates in Hz (default: 25 50 100 250)')
    parser.add_argument('--scenarios', nargs='+', default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument('--no-old', action='store_true', help='skip the old scheme')
    parser.add_argument('--rate-margin', type=float, default=AUTOPILOT_RATE_MARGIN,
                        help='rate_margin of the new scheme, rad/s (default: %(default)s)')
    parser.add_argument('--out', default='out/bench', help='where autopilot.json goes')
    return parser


def main(argv=None) -> int:
    """Run the matrix, print the table and write autopilot.json."""
    args = build_parser().parse_args(argv)
    old_settings, quad = load_controller_settings(), load_quadrotor_params()
    new_settings = autopilot_settings(args.rate_margin, old_settings)
    if args.quick:
        selected = [Cell('ideal', 0.0, 0.02, 50.0, 'issue'),
                    Cell('first_order', 0.03, 0.05, 50.0, 'case2')]
    else:
        selected = cells(tuple(args.telemetry), tuple(args.scenarios))
    print(HEADER)
    rows, failing = [], 0
    for cell in selected:
        new = run_cell(cell, 'new', new_settings, quad)
        old = None if args.no_old else run_cell(cell, 'old', old_settings, quad)
        failures = acceptance_failures(cell, new)
        failing += bool(failures)
        print(format_row(cell, new, old) + ('' if not failures else '  <- ' + '; '.join(
            failures)), flush=True)
        rows.append({'cell': cell.__dict__, 'new': new, 'old': old, 'failures': failures})
    print(f'{len(selected) - failing} of {len(selected)} cells meet the acceptance (new scheme)')
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'autopilot.json').write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
