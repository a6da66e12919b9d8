"""
flmpc-bench autopilot: the in-process matrix, flmpc_rate (and flmpc) behind simulated rate loops.

A controller flies ``AutopilotVehicle`` through two ``DelayLine``s (flmpc_ros.sim.autopilot):
the vehicle's state goes down at the telemetry rate, the body-rate target goes up every
Ts. Cells: rate loop {ideal, first order tau 10/30/60 ms, px4_pid, px4_like with the yaw
loop's 63 % time 0.1/0.3/0.6 s and motors 15/40 ms} x one-way latency {0, 20, 50, 100 ms;
+-10 ms jitter where > 0} x telemetry rate x scenario:

- ``issue``: the steps of issue 14 (roll -0.25, pitch -0.2, yaw 0.5 rad, NED) from hover;
- ``case2``: paper case 2 (config/scenarios/case2.yaml), the lockstep reference times;
- ``yaw_wrap``: a yaw step through +-pi (2.6 -> -2.6 rad, the short way round).

Controllers (``--controllers``): ``flmpc_rate`` (``rate_margin`` = ``AUTOPILOT_RATE_MARGIN``;
the link delay set to the true mean latency, as a bridge measures it; its rate-loop model
the shipped one for the lag loops and, for px4_like, the one flmpc-identify's fit gives
from open-loop rate steps on that vehicle, ``identified_settings``) and ``flmpc`` (the
torque-level controller with config/flmpc.yaml as it is, its next-step ``predicted_rates``
sent). Per cell: settling per axis (flmpc_ros.sim.metrics), overshoot, max |omega| /
omega_max, the final error, the zero crossings per axis after first settling, the last
second's peak-to-peak, converged (final error < 0.02 rad and <= 3 crossings) and the
controller's process time per step. On px4_like cells the settling is set against the
rate-loop-limited bound: the autopilot's own attitude loop flying the same step
(``own_attitude_settling``).

``--robustness``: the px4_like vehicle (yaw 0.3 s, 30 ms motors) flown with the identified
model's times divided by true/assumed ratios 0.25 .. 4 (identification off): per axis,
converged or not, and the settling. Two tables: the identified model with the uncertainty
flmpc-identify writes (8 s runs), and the same model in the robust setting of
config/rate_loop_px4_default.yaml, for a model known to within 4x each way (60 s runs: it is
slow by design; docs/autopilot_controller.md, the robustness table).

``--identification``: case 2 on each px4_like loop at 0/50/100 ms, flmpc_rate from the
shipped prior with ``rate_loop_identify`` on: each axis's 63 % time at the end of an 8 s run
against the vehicle's own from an open-loop rate step (``identify_cell``; the issue asks
for 15 %).

Usage: ``flmpc-bench autopilot [--quick] [--telemetry 50 ...] [--rate-margin 0.15]
[--controllers flmpc_rate flmpc] [--robustness] [--identification] [--out DIR]``.
"""

import argparse
from dataclasses import dataclass
import functools
import itertools
import json
import math
from pathlib import Path
import sys
from types import MappingProxyType

from flmpc_ros.core.config import (
    config_dir, load_controller_settings, load_quadrotor_params, read_parameter_file)
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.rate_loop import (
    fit_rate_loop, margin_for_peak_gain, MODEL_UNCERTAINTY_FLOOR, peak_gains)
from flmpc_ros.ros import wiring
from flmpc_ros.sim.autopilot import (
    AutopilotVehicle, DelayLine, px4_like_time_to_63, run_autopilot_loop)
from flmpc_ros.sim.metrics import (
    AXES, CONVERGED_BAND_RAD, limit_cycle_metrics, MAX_CROSSINGS, step_response, wrap_angle)
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
import numpy as np

RATE_LOOP_CELLS = (('ideal', 0.0), ('first_order', 0.01), ('first_order', 0.03),
                   ('first_order', 0.06), ('px4_pid', 0.0))
# px4_like: (yaw loop 63 % time s, motor lag s)
PX4_LIKE_CELLS = tuple((yaw, motor) for yaw in (0.1, 0.3, 0.6) for motor in (0.015, 0.04))
# the run behind a yaw loop up to 0.3 s to 63 %; behind a slower one longer in proportion:
# PX4's own attitude law needs 14 s to settle case 2's yaw behind the 0.6 s loop
# (docs/autopilot_controller.md)
PX4_LIKE_DURATION_S = 8.0
PX4_LIKE_DURATION_YAW_S = 0.3
ROBUSTNESS_RATIOS = (0.25, 0.5, 1.0, 2.0, 4.0)
# the robust setting, a rate-loop model known only to within 4x each way: these keys of the
# shipped file for an unfitted PX4 (planned on the short end of its lags, the reference time
# 3 times the long end's 63 % time: docs/autopilot_controller.md, the robustness table)
ROBUST_FILE = 'rate_loop_px4_default.yaml'
ROBUST_KEYS = ('rate_loop_uncertainty', 'flmpc_rate.short_lags', 'flmpc_rate.reference_factor')
ROBUST_DURATION_S = 60.0  # the yaw step behind a loop 4x faster than assumed settles in ~48 s
# --identification: case 2 from the shipped prior, the estimate at the end of the run
IDENTIFICATION_DURATION_S = 8.0
IDENTIFICATION_LATENCIES_S = (0.0, 0.05, 0.1)
IDENTIFICATION_TOLERANCE = 0.15     # acceptance: each axis's 63 % time within 15 %
CONTROLLERS = ('flmpc_rate', 'flmpc')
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


@functools.lru_cache(maxsize=1)
def robust_overrides() -> MappingProxyType:
    """Return the robust setting: the ``ROBUST_KEYS`` of config/``ROBUST_FILE``."""
    values = read_parameter_file(config_dir() / ROBUST_FILE)
    return MappingProxyType({key: values[key] for key in ROBUST_KEYS})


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
    yaw_time_s: float = 0.3      # px4_like: the yaw loop's 63 % time
    motor_tau_s: float = 0.03    # px4_like: the motors' lag

    @property
    def label(self) -> str:
        loop = self.rate_loop
        if self.rate_loop == 'first_order':
            loop = f'tau {1e3 * self.tau_s:.0f} ms'
        elif self.rate_loop == 'px4_like':
            loop = f'px4 y{self.yaw_time_s:.1f} m{1e3 * self.motor_tau_s:.0f}'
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
          latencies=LATENCIES_S, px4_like=()) -> list:
    """Return every cell of the matrix, in a fixed order (``px4_like``: (yaw, motor) pairs)."""
    lag = [Cell(loop, tau, latency, rate, scenario) for scenario, (loop, tau), latency, rate
           in itertools.product(scenarios, rate_loops, latencies, telemetry_hz)]
    return lag + [Cell('px4_like', 0.0, latency, rate, scenario, yaw, motor)
                  for scenario, (yaw, motor), latency, rate
                  in itertools.product(scenarios, px4_like, latencies, telemetry_hz)]


def cell_seed(cell: Cell) -> int:
    """Return a fixed seed per cell (the jitter of both links)."""
    text = f'{cell.rate_loop}/{cell.tau_s}/{cell.latency_s}/{cell.telemetry_hz}/{cell.scenario}'
    if cell.rate_loop == 'px4_like':
        text += f'/{cell.yaw_time_s}/{cell.motor_tau_s}'
    return sum((i + 1) * ord(c) for i, c in enumerate(text))


def make_vehicle(cell: Cell, quad, x0, settings):
    """Return the cell's simulated autopilot."""
    return AutopilotVehicle(cell.rate_loop, tau_s=cell.tau_s or 0.03, quad=quad, x0=x0,
                            rate_max=settings['rate_max'], settings=settings,
                            motor_tau_s=cell.motor_tau_s, yaw_time_s=cell.yaw_time_s)


@functools.lru_cache(maxsize=16)
def identified_model(yaw_time_s: float, motor_tau_s: float, seed: int = 5):
    """
    Return ((tau1, tau2, delay), uncertainty, peak gain) of the px4_like vehicle's rate steps.

    What a user does with flmpc-identify on a log of the real autopilot: random rate
    steps held 1.5 s on each axis (open loop), fitted by flmpc_ros.core.rate_loop.
    """
    rng = np.random.default_rng(seed)
    vehicle = AutopilotVehicle('px4_like', motor_tau_s=motor_tau_s, yaw_time_s=yaw_time_s)
    t, setpoints, rates = [], [], []
    for k in range(12000):
        if k % 1500 == 0:
            vehicle.command(rates_frd=rng.uniform(-0.8, 0.8, 3))
        if k % 10 == 0:
            t.append(k * 1e-3)
            setpoints.append(vehicle.rate_setpoint)
            rates.append(vehicle.state[3:6])
        vehicle.step(1e-3)
    t, setpoints, rates = np.array(t), np.array(setpoints), np.array(rates)
    fits = fit_rate_loop(t, setpoints, t, rates)
    params = tuple(tuple(float(getattr(f, key)) for f in fits)
                   for key in ('tau1_s', 'tau2_s', 'delay_s'))
    uncertainty = max(max(f.relative_uncertainty() for f in fits), MODEL_UNCERTAINTY_FLOOR)
    return params, uncertainty, tuple(1.0 if g is None else g
                                      for g in peak_gains(t, setpoints, t, rates, fits))


def identified_settings(cell: Cell, settings, ratio: float = 1.0):
    """Return ``settings`` with the px4_like cell's identified model (times / ``ratio``)."""
    if cell.rate_loop != 'px4_like':
        return settings
    (tau1, tau2, delay), uncertainty, peak_gain = identified_model(cell.yaw_time_s,
                                                                   cell.motor_tau_s)
    scale = 1.0 / ratio
    # the model has no overshoot; the loop's does: the rate bounds backed off by its peak
    # gain, as flmpc-identify writes them, so that no command within can pass the bound
    margin = np.maximum(settings['rate_margin'], margin_for_peak_gain(
        peak_gain, settings['rate_min'], settings['rate_max']))
    return settings.replace(rate_loop_tau_s=[v * scale for v in tau1],
                            rate_loop_tau2_s=[v * scale for v in tau2],
                            rate_loop_delay_s=[min(v * scale, 0.2) for v in delay],
                            rate_loop_uncertainty=uncertainty, rate_loop_identify=False,
                            rate_margin=margin.tolist())


def run_seconds(rate_loop: str, yaw_time_s: float, duration_s: float = DURATION_S) -> float:
    """Return a run's time behind ``rate_loop``: px4_like stretched with its yaw 63 % time."""
    if rate_loop != 'px4_like':
        return duration_s
    return max(duration_s, PX4_LIKE_DURATION_S * max(1.0, yaw_time_s / PX4_LIKE_DURATION_YAW_S))


def cell_duration(cell: Cell, duration_s: float = DURATION_S) -> float:
    """Return a cell's run time (``run_seconds`` of its rate loop)."""
    return run_seconds(cell.rate_loop, cell.yaw_time_s, duration_s)


def run_cell(cell: Cell, controller: str = 'flmpc_rate', settings=None, quad=None,
             duration_s: float = DURATION_S, ratio: float = 1.0, overrides=None) -> dict:
    """
    Run one cell with one controller ('flmpc_rate' or 'flmpc') and measure it.

    ``settings``: the controller's (default: config/flmpc.yaml for flmpc, with
    ``autopilot_settings`` for flmpc_rate, and its identified model on px4_like cells,
    the times divided by ``ratio``); the vehicle's PID and bounds come from them too.
    ``overrides``: settings that win over those (e.g. ``robust_overrides()``).
    """
    if settings is None:
        settings = autopilot_settings() if controller == 'flmpc_rate' \
            else load_controller_settings()
    if controller == 'flmpc_rate':
        settings = identified_settings(cell, settings, ratio)
    if overrides:
        settings = settings.replace(**overrides)
    quad = quad if quad is not None else load_quadrotor_params()
    result = fly_cell(cell, controller, settings, quad, cell_duration(cell, duration_s))
    x0, setpoint = scenario_setpoint(cell.scenario)
    return measure(result, x0, setpoint, settings['rate_max']) | {
        'cpu_ms_per_step': 1e3 * result.cpu_per_step_s, 'fallbacks': result.fallbacks}


def fly_cell(cell: Cell, controller: str, settings, quad, duration_s: float):
    """Fly the cell's scenario with ``settings`` as they are; return the LoopResult."""
    return fly_controller(cell, make_controller(controller, settings, quad), settings, quad,
                          duration_s)


def fly_controller(cell: Cell, controller, settings, quad, duration_s: float):
    """Fly the cell's scenario with a controller instance; return the LoopResult."""
    x0, setpoint = scenario_setpoint(cell.scenario)
    vehicle = make_vehicle(cell, quad, x0, settings)
    jitter = JITTER_S if cell.latency_s > 0.0 else 0.0
    seed = cell_seed(cell)
    downlink = DelayLine(cell.latency_s, jitter, seed=seed)
    uplink = DelayLine(cell.latency_s, jitter, seed=seed + 1)
    return run_autopilot_loop(controller, vehicle, setpoint, duration_s, ts=settings['ts'],
                              telemetry_hz=cell.telemetry_hz, downlink=downlink,
                              uplink=uplink, link_delay_s=cell.latency_s)


def identify_cell(cell: Cell, settings, quad, duration_s: float = IDENTIFICATION_DURATION_S):
    """
    Fly a px4_like cell with the online identification on; return its row.

    ``settings`` as they are, ``rate_loop_identify`` set: the identified 63 % time per axis
    at the end of the run against the vehicle's own (``px4_like_time_to_63``), the error,
    whether each axis was confident, and the run's convergence.
    """
    settings = settings.replace(rate_loop_identify=True)
    controller = make_controller('flmpc_rate', settings, quad)
    result = fly_controller(cell, controller, settings, quad, duration_s)
    report = controller.estimator_report()
    truth = px4_like_time_to_63(quad, settings, cell.motor_tau_s, cell.yaw_time_s)
    identified = np.array(report['rate_loop_time_to_63_s'])
    x0, setpoint = scenario_setpoint(cell.scenario)
    return {'cell': cell.__dict__, 'truth_s': truth.tolist(), 'identified_s': identified.tolist(),
            'error': (identified / truth - 1.0).tolist(),
            'confident': report['rate_loop_confident'], 'fits_run': report['rate_loop_fits_run'],
            'peak_gains': report['rate_loop_peak_gains'], 'rate_margin': report['rate_margin'],
            **measure(result, x0, setpoint, settings['rate_max'])}


def format_identification(row) -> str:
    cell = Cell(**row['cell'])
    axes = '  '.join(f'{axis} {truth:.3f} -> {found:.3f} s ({100 * error:+4.0f} %'
                     f"{'' if confident else ', not confident'})"
                     for axis, truth, found, error, confident in zip(
                         AXES, row['truth_s'], row['identified_s'], row['error'],
                         row['confident']))
    within = all(row['confident']) and max(map(abs, row['error'])) <= IDENTIFICATION_TOLERANCE
    verdict = 'within' if within else 'NOT within'
    return f'{cell.label} | {axes} | {verdict} {100 * IDENTIFICATION_TOLERANCE:.0f} %'


@functools.lru_cache(maxsize=64)
def own_attitude_settling(scenario: str, yaw_time_s: float, motor_tau_s: float,
                          duration_s: float = PX4_LIKE_DURATION_S) -> dict:
    """
    Return per axis the settling of the autopilot's own attitude loop on a scenario's step.

    The rate-loop-limited bound of a px4_like cell: the attitude P law (MC_*_P) flying the
    setpoint itself, behind the same rate loop, with no link in between.
    """
    settings, quad = load_controller_settings(), load_quadrotor_params()
    x0, setpoint = scenario_setpoint(scenario)
    vehicle = AutopilotVehicle('px4_like', quad=quad, x0=x0, rate_max=settings['rate_max'],
                               settings=settings, motor_tau_s=motor_tau_s,
                               yaw_time_s=yaw_time_s)
    vehicle.command(attitude_euler=setpoint)
    count = int(round(duration_s / 1e-3))
    states = np.empty((count + 1, 6))
    states[0] = vehicle.state
    for k in range(count):
        vehicle.step(1e-3)
        states[k + 1] = vehicle.state
    result = type('Run', (), {'t': np.arange(count + 1) * 1e-3, 'state': states})
    return measure(result, x0, setpoint, settings['rate_max'])['settling_s']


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
        'final_error_per_axis_rad': dict(zip(AXES, np.abs(error[-1]).tolist())),
        'crossings': cycle['crossings'],
        'peak_to_peak_last_s_rad': cycle['peak_to_peak_last_s_rad'],
        'converged': finite and cycle['converged'],
    }


def settling_target(cell: Cell):
    """Return the settling bound per axis of a cell (None where the issue sets none)."""
    if cell.scenario == 'case2' and cell.tau_s <= 0.03 and cell.latency_s <= 0.05 \
            and cell.rate_loop in ('ideal', 'first_order'):
        return tuple(1.5 * t for t in LOCKSTEP_SETTLING_S)
    return None


def acceptance_failures(cell: Cell, row: dict) -> list:
    """Return what in a flmpc_rate row breaks the acceptance (empty: none)."""
    failures = []
    if not row['converged']:
        crossings = max((v or 0) for v in row['crossings'].values())
        failures.append(f"not converged: ends {row['final_error_rad']:.4f} rad off, "
                        f'{crossings} crossings')
    if row['rate_violations']:
        failures.append(f"{row['rate_violations']} samples > 1 % over the rate bound")
    bound = settling_target(cell)
    if bound is not None:
        for axis, limit in zip(AXES, bound):
            value = row['settling_s'][axis]
            if value is None or value > limit:
                failures.append(f'{axis} settles in {value} s > {limit:.2f} s')
    return failures


def _format_settling(settling) -> str:
    return '/'.join('  -  ' if settling[a] is None else f'{settling[a]:5.2f}' for a in AXES)


def format_row(cell: Cell, row: dict, other=None) -> str:
    """Return one line of the table: flmpc_rate, then (if run) flmpc."""
    def part(row):
        overshoot = max((v or 0.0) for v in row['overshoot_pct'].values())
        state = 'DIVERGED' if row['diverged'] else ('ok' if row['converged'] else 'off')
        crossings = '/'.join(str(row['crossings'][a]) for a in AXES)
        return (f"{_format_settling(row['settling_s'])} {overshoot:5.1f}% "
                f"{row['max_rate_ratio']:5.2f} {row['final_error_rad']:7.4f} {crossings:8s} "
                f"{state:8s} {row['cpu_ms_per_step']:5.2f}")
    text = f'{cell.label} | {part(row)}'
    if cell.rate_loop == 'px4_like' and cell.scenario != 'yaw_wrap':
        bound = own_attitude_settling(cell.scenario, cell.yaw_time_s, cell.motor_tau_s,
                                      cell_duration(cell))
        text += f' | own loop {_format_settling(bound)}'
    if other is not None:
        text += f' | {part(other)}'
    return text


HEADER = ('scenario rate loop   latency tel | flmpc_rate: settling r/p/y s, overshoot, '
          'max|w|/wmax, final rad, crossings r/p/y, state, cpu ms | px4_like: the autopilot '
          'flying it with its own attitude loop settling r/p/y s | flmpc: the same as flmpc_rate')


def robustness(quad, settings, scenarios=('issue', 'case2'), ratios=ROBUSTNESS_RATIOS,
               duration_s=PX4_LIKE_DURATION_S, overrides=None, label='identified') -> list:
    """Return the robustness rows: per ratio true/assumed and scenario, per-axis verdicts."""
    rows = []
    for scenario, ratio in itertools.product(scenarios, ratios):
        cell = Cell('px4_like', 0.0, 0.02, 50.0, scenario, 0.3, 0.03)
        row = run_cell(cell, 'flmpc_rate', settings, quad, duration_s, ratio=ratio,
                       overrides=overrides)
        rows.append({'setting': label, 'scenario': scenario, 'ratio': ratio, **row})
    return rows


def format_robustness(row) -> str:
    final = row['final_error_per_axis_rad']

    def verdict(axis):
        ok = final[axis] < FINAL_BAND_RAD and row['crossings'][axis] <= MAX_CROSSINGS
        return f"{axis} {'ok' if ok else 'NO'} ({final[axis]:.3f} rad, {row['crossings'][axis]} x)"
    verdicts = '  '.join(verdict(axis) for axis in AXES)
    return (f"{row['setting']:10s} {row['scenario']:6s} true/assumed {row['ratio']:4.2f} | "
            f"{verdicts} | settling {_format_settling(row['settling_s'])} s")


def build_parser():
    parser = argparse.ArgumentParser(prog='flmpc-bench autopilot',
                                     description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true', help='3 cells only (CI)')
    parser.add_argument('--telemetry', type=float, nargs='+', default=list(TELEMETRY_HZ),
                        help='telemetry rates in Hz (default: 25 50 100 250)')
    parser.add_argument('--latencies-ms', type=float, nargs='+',
                        default=[1e3 * v for v in LATENCIES_S])
    parser.add_argument('--scenarios', nargs='+', default=list(SCENARIOS), choices=SCENARIOS)
    parser.add_argument('--rate-loops', nargs='+', default=['lag', 'px4_like'],
                        choices=('lag', 'px4_like'),
                        help='lag: ideal, first order, px4_pid; px4_like: PX4-like loops')
    parser.add_argument('--controllers', nargs='+', default=['flmpc_rate'], choices=CONTROLLERS,
                        help='flmpc_rate (the acceptance), flmpc beside it')
    parser.add_argument('--rate-margin', type=float, default=AUTOPILOT_RATE_MARGIN,
                        help='rate_margin of flmpc_rate, rad/s (default: %(default)s)')
    parser.add_argument('--robustness', action='store_true',
                        help='the true/assumed rate-loop time table instead of the matrix')
    parser.add_argument('--identification', action='store_true',
                        help='the online identification after a case-2 step on the px4_like '
                             'loops instead of the matrix')
    parser.add_argument('--out', default='out/bench', help='where autopilot.json goes')
    return parser


def main(argv=None) -> int:
    """Run the matrix (or the robustness table), print it and write autopilot.json."""
    args = build_parser().parse_args(argv)
    plain_settings, quad = load_controller_settings(), load_quadrotor_params()
    rate_settings = autopilot_settings(args.rate_margin, plain_settings)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.robustness:
        rows = robustness(quad, rate_settings) + robustness(
            quad, rate_settings, duration_s=ROBUST_DURATION_S, overrides=robust_overrides(),
            label='robust')
        for row in rows:
            print(format_robustness(row), flush=True)
        (out / 'autopilot_robustness.json').write_text(json.dumps(rows, indent=1, default=str))
        return 0
    if args.identification:
        rows = [identify_cell(Cell('px4_like', 0.0, latency, telemetry, 'case2', yaw, motor),
                              rate_settings, quad)
                for (yaw, motor), latency, telemetry in itertools.product(
                    PX4_LIKE_CELLS, IDENTIFICATION_LATENCIES_S, args.telemetry)]
        for row in rows:
            print(format_identification(row), flush=True)
        (out / 'autopilot_identification.json').write_text(
            json.dumps(rows, indent=1, default=str))
        return 0
    if args.quick:
        selected = [Cell('ideal', 0.0, 0.02, 50.0, 'issue'),
                    Cell('first_order', 0.03, 0.05, 50.0, 'case2'),
                    Cell('px4_like', 0.0, 0.05, 50.0, 'issue', 0.3, 0.03)]
    else:
        lag = RATE_LOOP_CELLS if 'lag' in args.rate_loops else ()
        px4 = PX4_LIKE_CELLS if 'px4_like' in args.rate_loops else ()
        selected = cells(tuple(args.telemetry), tuple(args.scenarios), lag,
                         tuple(1e-3 * v for v in args.latencies_ms), px4)
    print(HEADER)
    rows, failing = [], 0
    for cell in selected:
        results = {name: run_cell(cell, name, rate_settings if name == 'flmpc_rate'
                                  else plain_settings, quad) for name in args.controllers}
        main_name = args.controllers[0]
        failures = acceptance_failures(cell, results[main_name]) \
            if main_name == 'flmpc_rate' else []
        failing += bool(failures)
        other = results.get('flmpc') if main_name == 'flmpc_rate' else None
        print(format_row(cell, results[main_name], other)
              + ('' if not failures else '  <- ' + '; '.join(failures)), flush=True)
        rows.append({'cell': cell.__dict__, **results, 'failures': failures})
    print(f'{len(selected) - failing} of {len(selected)} cells meet the acceptance '
          f'({args.controllers[0]})')
    (out / 'autopilot.json').write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
