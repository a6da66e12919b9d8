"""
Tests of flmpc_ros.sim.metrics on synthetic traces whose answers follow analytically.

First-order responses 1 - exp(-t/tau) settle to 2 % at tau ln 50 and rise 10-90 %
in tau ln 9; an underdamped second-order step overshoots by
exp(-pi zeta / sqrt(1 - zeta^2)); a sine's RMS is amplitude / sqrt(2).
"""

import json
import math

from flmpc_ros.sim.metrics import (AXES, compute_metrics, limit_cycle_metrics, METRIC_KEYS,
                                   wrap_angle, zero_crossings)
from flmpc_ros.sim.scenario import parse_scenario
from flmpc_ros.sim.simulation import Trace
import numpy as np
import pytest

TORQUE_MAX = np.array([1.0, 1.0, 1.0])
RATE_MAX = np.array([1.5, 1.5, 1.5])


def _scenario(reference, duration_s):
    return parse_scenario({'name': 'metrics-test', 'duration_s': duration_s,
                           'initial_state': [0.0] * 6, 'reference': reference,
                           'controllers': ['flmpc']}, '<metrics test>')


def _trace(scenario, t, angles, rates=None, torque=None, step_time_s=None, fallback=None):
    """Build a Trace with the given plant-rate signals; the control-rate part is filler."""
    n = len(t)
    k = 4 if step_time_s is None else len(step_time_s)
    return Trace(
        scenario=scenario.name, controller='synthetic', ts=0.01, plant_rate_hz=1000.0,
        t=t, reference=scenario.reference_at(t),
        state=np.column_stack((angles, np.zeros((n, 3)) if rates is None else rates)),
        torque=np.zeros((n, 3)) if torque is None else torque,
        disturbance=np.zeros((n, 3)), t_control=np.arange(k) * 0.01,
        reference_control=np.zeros((k, 3)), measured=np.zeros((k, 6)),
        torque_command=np.zeros((k, 3)),
        step_time_s=np.full(k, 1e-3) if step_time_s is None else np.asarray(step_time_s),
        qp_time_s=np.zeros(k), iterations=np.zeros(k, dtype=int),
        status=np.array(['solved'] * k, dtype=object),
        fallback=np.zeros(k, dtype=bool) if fallback is None else np.asarray(fallback),
        guard_active=np.zeros(k, dtype=bool), cost=np.zeros(k))


def _metrics(scenario, trace, **kwargs):
    return compute_metrics(trace, scenario, TORQUE_MAX, RATE_MAX, **kwargs)


def _second_order_step(t, zeta, wn):
    """Return the unit step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zeta < 1."""
    wd = wn * math.sqrt(1.0 - zeta ** 2)
    return 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1.0 - zeta ** 2) * np.sin(
        wd * t + math.acos(zeta))


def test_first_order_step():
    tau, size, duration = 0.25, 0.8, 3.0
    t = np.linspace(0.0, duration, 30001)
    scenario = _scenario({'roll': {'type': 'step', 'value': size, 'time_s': 0.0}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = size * (1.0 - np.exp(-t / tau))
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['settling_time_s']['roll'] == pytest.approx(tau * math.log(50.0), abs=1e-6)
    assert m['rise_time_s']['roll'] == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert m['overshoot_pct']['roll'] == 0.0
    # Axes without a step report None.
    for key in ('settling_time_s', 'rise_time_s', 'overshoot_pct'):
        assert m[key]['pitch'] is None and m[key]['yaw'] is None


def test_last_change_negative_step_at_later_time():
    """Steps 0 -> 0.5 at 0.2 s, then 0.5 -> -0.3 at 1 s: metrics are of the last one."""
    tau, duration, t_c = 0.1, 2.5, 1.0
    t = np.linspace(0.0, duration, 25001)
    scenario = _scenario({'pitch': {'type': 'steps', 'times_s': [0.2, t_c],
                                    'values': [0.5, -0.3]}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 1] = np.where(t < 0.2, 0.0, 0.5)
    after = t >= t_c
    angles[after, 1] = -0.3 + 0.8 * np.exp(-(t[after] - t_c) / tau)
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['settling_time_s']['pitch'] == pytest.approx(tau * math.log(50.0), abs=1e-6)
    assert m['rise_time_s']['pitch'] == pytest.approx(tau * math.log(9.0), abs=1e-6)
    assert m['overshoot_pct']['pitch'] == 0.0


@pytest.mark.parametrize('zeta', [0.2, 0.4, 0.7])
def test_second_order_overshoot(zeta):
    wn, size, duration = 6.0, 1.3, 6.0
    t = np.linspace(0.0, duration, 60001)
    scenario = _scenario({'yaw': {'type': 'step', 'value': size, 'time_s': 0.0}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 2] = size * _second_order_step(t, zeta, wn)
    m = _metrics(scenario, _trace(scenario, t, angles))
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    assert m['overshoot_pct']['yaw'] == pytest.approx(expected, rel=1e-5)


def test_overshoot_of_a_negative_step_counts_excursion_below_target():
    zeta, wn, duration = 0.3, 5.0, 5.0
    t = np.linspace(0.0, duration, 50001)
    scenario = _scenario({'roll': {'type': 'step', 'value': -0.4, 'time_s': 0.0,
                                   'initial': 0.2}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = 0.2 - 0.6 * _second_order_step(t, zeta, wn)
    m = _metrics(scenario, _trace(scenario, t, angles))
    expected = 100.0 * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    assert m['overshoot_pct']['roll'] == pytest.approx(expected, rel=1e-5)


def test_never_settles_and_never_rises():
    duration = 4.0
    t = np.linspace(0.0, duration, 4001)
    scenario = _scenario({'roll': {'type': 'step', 'value': 1.0, 'time_s': 0.0},
                          'pitch': {'type': 'step', 'value': 1.0, 'time_s': 0.0}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = 1.0 + 0.1 * np.cos(2 * np.pi * t)     # stays 10 % off at the end
    angles[:, 1] = 0.5 * (1.0 - np.exp(-t))              # only ever reaches 50 %
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['settling_time_s']['roll'] is None
    assert m['settling_time_s']['pitch'] is None
    assert m['rise_time_s']['pitch'] is None
    assert m['overshoot_pct']['roll'] == pytest.approx(10.0, rel=1e-9)


def test_already_settled_is_zero():
    t = np.linspace(0.0, 1.0, 1001)
    scenario = _scenario({'roll': {'type': 'step', 'value': 1.0, 'time_s': 0.0}}, 1.0)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = 1.0
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['settling_time_s']['roll'] == 0.0
    assert m['rise_time_s']['roll'] == 0.0


def test_sine_axis_has_no_step_metrics_and_rms_is_amplitude_over_root_two():
    amplitude, frequency, duration = 0.5, 0.5, 8.0      # four whole periods
    t = np.linspace(0.0, duration, 80001)
    scenario = _scenario({'roll': {'type': 'sine', 'amplitude': amplitude,
                                   'frequency_hz': frequency}}, duration)
    m = _metrics(scenario, _trace(scenario, t, np.zeros((len(t), 3))))
    assert m['rms_error_rad']['roll'] == pytest.approx(amplitude / math.sqrt(2.0), rel=1e-4)
    assert m['rms_error_rad']['pitch'] == 0.0
    assert m['settling_time_s']['roll'] is None
    assert m['rise_time_s']['roll'] is None
    assert m['overshoot_pct']['roll'] is None
    assert m['peak_error_last_half_rad']['roll'] == pytest.approx(amplitude, rel=1e-6)


def test_peak_error_last_half():
    tau, duration = 0.7, 4.0
    t = np.linspace(0.0, duration, 4001)
    scenario = _scenario({'pitch': {'type': 'step', 'value': 1.0, 'time_s': 0.0}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 1] = 1.0 - np.exp(-t / tau)
    m = _metrics(scenario, _trace(scenario, t, angles))
    # |error| = exp(-t/tau) falls, so its max over t >= T/2 is at T/2.
    assert m['peak_error_last_half_rad']['pitch'] == pytest.approx(
        math.exp(-duration / 2 / tau), rel=1e-12)
    expected_rms = math.sqrt(np.mean(np.exp(-2 * t / tau)))
    assert m['rms_error_rad']['pitch'] == pytest.approx(expected_rms, rel=1e-12)


def test_yaw_error_is_wrapped_but_roll_is_not():
    t = np.linspace(0.0, 2.0, 201)
    scenario = _scenario({'roll': {'type': 'constant', 'value': 3.1},
                          'yaw': {'type': 'constant', 'value': 3.1}}, 2.0)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = -3.1
    angles[:, 2] = -3.1          # 2 pi - 6.2 = 0.083 rad from 3.1 the short way
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['rms_error_rad']['yaw'] == pytest.approx(2 * math.pi - 6.2, rel=1e-12)
    assert m['peak_error_last_half_rad']['yaw'] == pytest.approx(2 * math.pi - 6.2, rel=1e-12)
    assert m['rms_error_rad']['roll'] == pytest.approx(6.2, rel=1e-12)


def test_yaw_step_a_whole_turn_away_measures_like_the_plain_step():
    tau, duration = 0.3, 3.0
    t = np.linspace(0.0, duration, 30001)
    scenario = _scenario({'yaw': {'type': 'step', 'value': 1.3, 'time_s': 0.0}}, duration)
    angles = np.zeros((len(t), 3))
    angles[:, 2] = 1.3 * (1.0 - np.exp(-t / tau)) - 2 * math.pi
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert m['settling_time_s']['yaw'] == pytest.approx(tau * math.log(50.0), abs=1e-6)
    assert m['rise_time_s']['yaw'] == pytest.approx(tau * math.log(9.0), abs=1e-6)


def test_wrap_angle_range():
    angles = np.array([-math.pi, math.pi, 3 * math.pi, -3 * math.pi, 0.5, 2 * math.pi + 0.5])
    np.testing.assert_allclose(wrap_angle(angles),
                               [math.pi, math.pi, math.pi, math.pi, 0.5, 0.5], atol=1e-12)


def test_constraint_violations_counted_per_sample():
    n = 100
    t = np.linspace(0.0, 1.0, n)
    scenario = _scenario({}, 1.0)
    rates = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    rates[0:7, 0] = 1.5 * 1.005            # within the 1 % tolerance: not counted
    rates[10:15, 1] = -1.5 * 1.02          # 5 samples over (negative side)
    torque[20:23, 2] = 1.02                # 3 samples over
    torque[30:32, 0] = -1.05               # 2 samples with both torque ...
    rates[30:32, 2] = 1.6                  # ... and rate over count once each
    trace = _trace(scenario, t, np.zeros((n, 3)), rates=rates, torque=torque)
    assert _metrics(scenario, trace)['constraint_violations'] == 5 + 3 + 2
    assert _metrics(scenario, trace, tolerance=0.0)['constraint_violations'] == 7 + 5 + 3 + 2
    m = _metrics(scenario, trace)
    assert m['max_abs_torque_nm'] == pytest.approx([1.05, 0.0, 1.02])
    assert m['max_abs_rate_rad_s'] == pytest.approx([1.5 * 1.005, 1.5 * 1.02, 1.6])


def test_failures_and_step_time_statistics():
    t = np.linspace(0.0, 1.0, 11)
    scenario = _scenario({}, 1.0)
    step_times = np.array([4.0, 1.0, 3.0, 2.0]) * 1e-3
    trace = _trace(scenario, t, np.zeros((11, 3)), step_time_s=step_times,
                   fallback=[False, True, True, False])
    m = _metrics(scenario, trace)
    assert m['solver_failures'] == 2
    # Sorted 1, 2, 3, 4 ms; p99 interpolates at position 0.99 * 3 = 2.97: 3 + 0.97.
    assert m['step_time_ms'] == pytest.approx({'mean': 2.5, 'median': 2.5, 'p99': 3.97,
                                               'max': 4.0})


def test_schema_is_plain_json():
    t = np.linspace(0.0, 2.0, 2001)
    scenario = _scenario({'roll': {'type': 'step', 'value': 0.2, 'time_s': 0.0},
                          'pitch': {'type': 'sine', 'amplitude': 0.1, 'frequency_hz': 1.0}},
                         2.0)
    angles = np.zeros((len(t), 3))
    angles[:, 0] = 0.2 * (1 - np.exp(-t / 0.1))
    m = _metrics(scenario, _trace(scenario, t, angles))
    assert tuple(m) == METRIC_KEYS
    for key in ('settling_time_s', 'rise_time_s', 'overshoot_pct', 'rms_error_rad',
                'peak_error_last_half_rad'):
        assert tuple(m[key]) == AXES
        assert all(v is None or type(v) is float for v in m[key].values())
    for key in ('max_abs_torque_nm', 'max_abs_rate_rad_s'):
        assert len(m[key]) == 3 and all(type(v) is float for v in m[key])
    assert type(m['constraint_violations']) is int
    assert type(m['solver_failures']) is int
    assert tuple(m['step_time_ms']) == ('mean', 'median', 'p99', 'max')
    assert json.loads(json.dumps(m, allow_nan=False)) == m


def test_metrics_use_the_true_state_not_the_measurement():
    t = np.linspace(0.0, 1.0, 101)
    scenario = _scenario({'roll': {'type': 'constant', 'value': 0.0}}, 1.0)
    trace = _trace(scenario, t, np.zeros((101, 3)))
    trace.measured[:] = 5.0                 # a wild measurement must not matter
    assert _metrics(scenario, trace)['rms_error_rad']['roll'] == 0.0


@pytest.mark.parametrize('torque_max, rate_max, tolerance', [
    ([1.0, 1.0], RATE_MAX, 0.01), (TORQUE_MAX, [1.5, -1.5, 1.5], 0.01),
    (TORQUE_MAX, RATE_MAX, -0.1), ([1.0, np.nan, 1.0], RATE_MAX, 0.01)])
def test_bad_bounds_raise(torque_max, rate_max, tolerance):
    t = np.linspace(0.0, 1.0, 11)
    scenario = _scenario({}, 1.0)
    with pytest.raises(ValueError):
        compute_metrics(_trace(scenario, t, np.zeros((11, 3))), scenario, torque_max,
                        rate_max, tolerance)


def test_zero_crossings_count_sign_changes_after_first_settling():
    """A decaying cosine from 0.5 rad: its sign changes once |e| <= 0.02, above 2 mrad."""
    t = np.arange(0.0, 10.0, 1e-3)
    error = 0.5 * np.exp(-0.5 * t) * np.cos(2.0 * np.pi * t)
    # by hand: the zeros of cos at t = 0.25 + k/2; count those after the first |e| <= 0.02
    # whose neighbouring peaks exceed the 2 mrad hysteresis on both sides
    first = t[np.flatnonzero(np.abs(error) <= 0.02)[0]]
    zeros = 0.25 + 0.5 * np.arange(20)
    peaks = 0.5 * np.exp(-0.5 * (zeros + 0.25))       # the peak after each zero
    before = 0.5 * np.exp(-0.5 * (zeros - 0.25))
    expected = int(np.count_nonzero((zeros > first) & (peaks >= 0.002) & (before >= 0.002)))
    assert zero_crossings(t, error) == expected


def test_limit_cycle_metrics_tell_a_cycle_from_a_settled_run():
    """A sustained 0.05 rad oscillation fails; a step that settles with noise passes."""
    t = np.arange(0.0, 6.0, 1e-3)
    cycle = np.column_stack([0.05 * np.sin(2.0 * np.pi * 1.0 * t)] * 3)
    result = limit_cycle_metrics(t, cycle)
    assert not result['converged']
    assert result['crossings']['roll'] >= 7
    assert result['peak_to_peak_last_s_rad']['yaw'] == pytest.approx(0.1, rel=0.02)
    rng = np.random.default_rng(1)
    settled = 0.5 * np.exp(-3.0 * t)[:, None] + rng.normal(0.0, 3e-4, (len(t), 3))
    result = limit_cycle_metrics(t, settled)
    assert result['converged'] and max(result['crossings'].values()) == 0
    offset = settled + 0.03
    assert not limit_cycle_metrics(t, offset)['converged']
    assert not limit_cycle_metrics(t, np.full((len(t), 3), np.nan))['converged']
