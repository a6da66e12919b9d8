"""
The replay engine of flmpc-replay: a controller stepped over a recorded flight.

``replay_open_loop`` steps a controller at the log's states (its memory seeded with the
applied torque where the log has it, else reset before every step) and returns a
``ReplayResult``; ``one_step_prediction`` integrates the plant model from each recorded
state to the next; ``replay_closed_loop`` flies the log's attitude setpoints in
simulation. The method is ``flmpc_ros.replay.cli``'s docstring; the report is
``flmpc_ros.replay.report``.
"""

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from flmpc_ros.core.model import QuadrotorPlant
from flmpc_ros.replay.logs import FlightLog
from flmpc_ros.sim.metrics import wrap_angle
import numpy as np

AXES = ('roll', 'pitch', 'yaw')
STATE_AXES = ('phi', 'theta', 'psi', 'p', 'q', 'r')
STEP_SPACING = 0.75         # least spacing of replayed states, in control periods
BOUND_TOLERANCE = 1e-6      # relative: a value this close to its bound is at it
VIOLATION_TOLERANCE = 0.01  # relative: beyond the bound by more than this, as metrics counts
HOLD_PERIODS = 5.0          # a held setpoint or torque older than this many periods is stale


@dataclass
class ReplayResult:
    """The open-loop replay of one controller over one log: arrays per step and counts."""

    t: np.ndarray                 # s, the replayed states' stamps
    state: np.ndarray             # (n, 6) core states
    reference: np.ndarray         # (n, 3) rad
    reference_from: str           # where the reference came from
    torque: np.ndarray            # (n, 3) N*m, the controller's (nan where not run)
    px4_torque: np.ndarray        # (n, 3) N*m, the log's applied torque held at each step
    predicted_rates: np.ndarray   # (n, 3) rad/s
    step_time_s: np.ndarray
    qp_time_s: np.ndarray
    fallback: np.ndarray          # bool per step
    ok: np.ndarray                # bool per step: the controller ran
    statuses: Counter
    skips: Counter
    refused: list                 # the first few states the controller refused, as text
    memory: str                   # how the controller's memory was handled
    prediction: dict              # ``one_step_prediction``'s result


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


def replay_open_loop(log: FlightLog, controller, settings, quad, scale,
                     seed=True) -> ReplayResult:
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
    return ReplayResult(
        t=t, state=states, reference=reference, reference_from=reference_from,
        torque=torque, px4_torque=px4, predicted_rates=predicted_rates,
        step_time_s=step_time, qp_time_s=qp_time, fallback=fallback, ok=ok,
        statuses=statuses, skips=skips, refused=refused,
        memory=('seeded with the applied torque (PX4 torque setpoint x torque_max_nm)'
                if seeding and log.torque_normalized else
                "seeded with the applied torque (the bag's command/torque)" if seeding
                else 'reset before every step' + (
                    ' (no applied torque in the log)' if applied is None else
                    ' (--memory reset)' if not seed else
                    f' ({type(controller).__name__} has no seed)')),
        prediction=one_step_prediction(log, quad, scale))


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
