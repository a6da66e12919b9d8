"""
Performance metrics of one closed-loop run.

Definitions (docs/reproduction.md quotes this block). Every metric uses the TRUE plant state
sampled at the plant rate, never the noisy measurement. The error of an axis is
``e = angle - reference``; for yaw it is wrapped to (-pi, pi], so a yaw that is a
whole turn away from its reference counts as on it.

Step metrics (``settling_time_s``, ``rise_time_s``, ``overshoot_pct``), per axis:
    They look at the LAST change of that axis's step/steps reference, at time t_c
    from ``a`` to ``b``, of size d = b - a (for yaw, d is wrapped to (-pi, pi], the
    way a controller that tracks yaw the shortest way round goes). Over t >= t_c the
    normalised response is y(t) = 1 + e(t) / d (0 at the start of the step, 1 on
    target). Axes whose reference is constant or a sine have no step: None.

    settling_time_s: time from t_c until |y - 1| <= 2 %, i.e. |angle - b| <= 0.02 |d|,
        holds for good, up to the end of the run. The instant it enters the band for
        the last time is interpolated linearly between plant samples. 0 if it never
        leaves the band, None if it is outside the band at the end of the run.
        (This is how this package reads the paper's "response time".)
    rise_time_s: t90 - t10, where t10 and t90 are the first instants after t_c at
        which y reaches 0.1 and 0.9 (interpolated). None if y never reaches 0.9.
    overshoot_pct: 100 * max(0, max over t >= t_c of y - 1): the largest excursion
        beyond b in the direction of d, in percent of |d|.

Whole-run metrics:
    rms_error_rad: per axis, sqrt(mean(e^2)) over every plant sample of the run.
    peak_error_last_half_rad: per axis, max |e| over the samples with
        t >= duration / 2 (the hold phase of the shipped scenarios).
    max_abs_torque_nm: per axis [x, y, z], max |U| of the applied controller torque
        (without the disturbance).
    max_abs_rate_rad_s: per axis [x, y, z], max |omega| of the true body rates.
    constraint_violations: number of plant samples at which any |U_i| > U_max,i (1 + tol)
        or any |omega_i| > omega_max,i (1 + tol), tol = ``tolerance`` (default 1 %).
        The bounds are taken as symmetric, as in the paper (|U| <= U_max).
    solver_failures: number of control steps whose StepInfo said fallback_used.
    step_time_ms: mean, median, 99th percentile (numpy's linear interpolation) and
        max of the wall time of each ``controller.step`` call, in milliseconds.

Limit-cycle metrics (``limit_cycle_metrics``; every autopilot and SITL result reports them):
    crossings: per axis, the zero crossings of e after the axis first settled, i.e. after
        the first instant with |e| <= ``CONVERGED_BAND_RAD``; a crossing is a move from
        e >= +h to e <= -h or back (hysteresis h = ``CROSSING_HYSTERESIS_RAD``), so
        sensor-level wobble about zero does not count and a sustained oscillation does.
        An axis that never settles has 0 crossings (its final error says it failed).
    peak_to_peak_last_s_rad: per axis, max e - min e over the last second of the run.
    converged: the final |e| < ``CONVERGED_BAND_RAD`` on every axis AND at most
        ``MAX_CROSSINGS`` crossings on every axis.

All values are plain floats, ints or None, so the result dumps straight to JSON.
"""

import math

import numpy as np

AXES = ('roll', 'pitch', 'yaw')
SETTLING_BAND = 0.02
RISE_LOW, RISE_HIGH = 0.1, 0.9
CONVERGED_BAND_RAD = 0.02     # a converged run ends within this of its setpoint, every axis
MAX_CROSSINGS = 3             # ... and crosses zero at most this often after first settling
CROSSING_HYSTERESIS_RAD = 0.002
LAST_WINDOW_S = 1.0
METRIC_KEYS = ('settling_time_s', 'rise_time_s', 'overshoot_pct', 'rms_error_rad',
               'peak_error_last_half_rad', 'max_abs_torque_nm', 'max_abs_rate_rad_s',
               'constraint_violations', 'solver_failures', 'step_time_ms')


def wrap_angle(angle):
    """Wrap angle(s) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


def tracking_error(trace) -> np.ndarray:
    """Return (N, 3) angle minus reference at plant rate, yaw wrapped to (-pi, pi]."""
    error = trace.state[:, 0:3] - trace.reference
    error[:, 2] = wrap_angle(error[:, 2])
    return error


def zero_crossings(t, error, band=CONVERGED_BAND_RAD,
                   hysteresis=CROSSING_HYSTERESIS_RAD) -> int:
    """Count the zero crossings of one axis's error after it first came within ``band``."""
    error = np.asarray(error, dtype=float)
    settled = np.flatnonzero(np.abs(error) <= band)
    if settled.size == 0:
        return 0
    count, side = 0, 0
    for value in error[settled[0]:]:
        now = 1 if value >= hysteresis else (-1 if value <= -hysteresis else 0)
        if now and side and now != side:
            count += 1
        if now:
            side = now
    return count


def limit_cycle_metrics(t, error) -> dict:
    """Return crossings and the last second's peak-to-peak per axis, and ``converged``."""
    t, error = np.asarray(t, dtype=float), np.asarray(error, dtype=float).reshape(len(t), -1)
    finite = bool(np.all(np.isfinite(error))) and len(t) > 0
    if not finite:
        return {'crossings': dict.fromkeys(AXES),
                'peak_to_peak_last_s_rad': dict.fromkeys(AXES),
                'final_error_rad': None, 'converged': False}
    last = error[t >= t[-1] - LAST_WINDOW_S]
    crossings = [zero_crossings(t, error[:, i]) for i in range(error.shape[1])]
    final = float(np.max(np.abs(error[-1])))
    return {'crossings': dict(zip(AXES, crossings)),
            'peak_to_peak_last_s_rad': _per_axis(np.ptp(last, axis=0)),
            'final_error_rad': final,
            'converged': final < CONVERGED_BAND_RAD and max(crossings) <= MAX_CROSSINGS}


def compute_metrics(trace, scenario, torque_max, rate_max, tolerance: float = 0.01) -> dict:
    """Compute the metrics of one run, as the module docstring defines them."""
    torque_max = _bound(torque_max, 'torque_max')
    rate_max = _bound(rate_max, 'rate_max')
    if not (math.isfinite(tolerance) and tolerance >= 0.0):
        raise ValueError(f'tolerance must be a finite number >= 0, got {tolerance!r}')
    error = tracking_error(trace)
    step = [step_response(trace.t, error[:, i], scenario.reference_changes(i), i == 2)
            for i in range(3)]
    last_half = trace.t >= 0.5 * scenario.duration_s
    return {
        'settling_time_s': _per_axis(s['settling_time_s'] for s in step),
        'rise_time_s': _per_axis(s['rise_time_s'] for s in step),
        'overshoot_pct': _per_axis(s['overshoot_pct'] for s in step),
        'rms_error_rad': _per_axis(np.sqrt(np.mean(error ** 2, axis=0))),
        'peak_error_last_half_rad': _per_axis(_column_max(np.abs(error[last_half]))),
        'max_abs_torque_nm': _triple(np.max(np.abs(trace.torque), axis=0)),
        'max_abs_rate_rad_s': _triple(np.max(np.abs(trace.state[:, 3:6]), axis=0)),
        'constraint_violations': count_violations(trace, torque_max, rate_max, tolerance),
        'solver_failures': int(np.count_nonzero(trace.fallback)),
        'step_time_ms': step_time_stats(trace.step_time_s),
    }


def step_response(t, error, changes, wrapped=False) -> dict:
    """Measure settling, rise and overshoot of the last change (all None if none)."""
    none = {'settling_time_s': None, 'rise_time_s': None, 'overshoot_pct': None}
    if not changes:
        return none
    change_time, start, target = changes[-1]
    size = float(wrap_angle(target - start)) if wrapped else target - start
    if size == 0.0:
        return none
    after = t >= change_time - 1e-12
    t_after = t[after] - change_time
    progress = 1.0 + error[after] / size   # 0 where the step starts, 1 on target
    return {
        'settling_time_s': settling_time(t_after, progress),
        'rise_time_s': rise_time(t_after, progress),
        'overshoot_pct': float(100.0 * max(0.0, np.max(progress) - 1.0)),
    }


def settling_time(t, progress, band: float = SETTLING_BAND):
    """Return the time after which |progress - 1| <= band holds to the end (None: never)."""
    distance = np.abs(progress - 1.0) - band      # > 0 outside the band
    outside = np.flatnonzero(distance > 0.0)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return None
    return float(_crossing(t[last], t[last + 1], distance[last], distance[last + 1]))


def rise_time(t, progress):
    """Return t90 - t10 of a normalised response; None if it never reaches 0.9."""
    t10 = _first_crossing(t, progress, RISE_LOW)
    t90 = _first_crossing(t, progress, RISE_HIGH)
    if t10 is None or t90 is None:
        return None
    return float(t90 - t10)


def _first_crossing(t, signal, level):
    """Return the first instant ``signal`` reaches ``level`` from below, interpolated."""
    reached = np.flatnonzero(signal >= level)
    if reached.size == 0:
        return None
    i = reached[0]
    if i == 0:
        return float(t[0])
    return _crossing(t[i - 1], t[i], signal[i - 1] - level, signal[i] - level)


def _crossing(t0, t1, f0, f1):
    """Return where the straight line through (t0, f0), (t1, f1) crosses zero."""
    if f0 == f1:
        return float(t1)
    return float(t0 + (t1 - t0) * f0 / (f0 - f1))


def count_violations(trace, torque_max, rate_max, tolerance: float = 0.01) -> int:
    """Count plant samples where a torque or body rate exceeds its bound by > tolerance."""
    torque_out = np.abs(trace.torque) > torque_max * (1.0 + tolerance)
    rate_out = np.abs(trace.state[:, 3:6]) > rate_max * (1.0 + tolerance)
    return int(np.count_nonzero(np.any(torque_out | rate_out, axis=1)))


def step_time_stats(step_time_s) -> dict:
    """Return mean, median, p99 and max of the step times, in milliseconds."""
    ms = 1e3 * np.asarray(step_time_s, dtype=float)
    if ms.size == 0:
        return {'mean': None, 'median': None, 'p99': None, 'max': None}
    return {'mean': _plain(np.mean(ms)), 'median': _plain(np.median(ms)),
            'p99': _plain(np.percentile(ms, 99.0)), 'max': _plain(np.max(ms))}


def _bound(values, what: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.shape != (3,) or not np.all(np.isfinite(array)) or np.any(array <= 0.0):
        raise ValueError(f'{what} must be 3 finite numbers > 0, got {values!r}')
    return array


def _column_max(values) -> np.ndarray:
    if values.shape[0] == 0:
        return np.full(values.shape[1], np.nan)
    return np.max(values, axis=0)


def _plain(value):
    """Return a JSON-able float, or None for NaN/inf (a diverged run must still dump)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _per_axis(values) -> dict:
    return {axis: _plain(value) for axis, value in zip(AXES, values)}


def _triple(values) -> list:
    return [_plain(value) for value in values]
