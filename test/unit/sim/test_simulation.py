"""
Tests of flmpc_ros.sim.simulation and of the noise and disturbance layers.

The runner is checked against an explicit rollout written out here (the same plant
stepped by hand with the same held torques) using a small test-only PD controller,
and against the closed-form response of a rigid body to a constant torque.
"""

import math

from flmpc_ros.core.controllers.base import StepInfo
from flmpc_ros.core.model import QuadrotorParams, QuadrotorPlant
from flmpc_ros.sim.scenario import MeasurementNoise, parse_scenario, TorqueDisturbance
from flmpc_ros.sim.simulation import plant_steps_per_control_step, run_closed_loop
import numpy as np
import pytest

PARAMS = QuadrotorParams()
TS = 0.01


class PDTestController:
    """Test-only helper with the AttitudeController interface: saturated PD per axis."""

    name = 'pd-test'

    def __init__(self, kp=(0.4, 0.4, 0.3), kd=(0.08, 0.08, 0.1), limit=1.0, fallback_every=7):
        self.kp = np.asarray(kp)
        self.kd = np.asarray(kd)
        self.limit = limit
        self.fallback_every = fallback_every
        self.failures = 0
        self.resets = 0
        self.calls = 0

    def reset(self):
        """Forget the call count (a run must start from here)."""
        self.resets += 1
        self.calls = 0

    def step(self, state, reference):
        """Return the PD torque and a StepInfo whose fields vary so recording shows."""
        state = np.asarray(state, dtype=float)
        torque = self.kp * (np.asarray(reference) - state[:3]) - self.kd * state[3:]
        torque = np.clip(torque, -self.limit, self.limit)
        fallback = self.calls % self.fallback_every == 0
        self.failures += int(fallback)
        info = StepInfo(qp_time_s=1e-6 * self.calls, status=f'call {self.calls}',
                        iterations=self.calls, fallback_used=fallback,
                        guard_active=self.calls % 2 == 1, cost=float(self.calls) ** 2)
        self.calls += 1
        return torque, info


class ZeroController(PDTestController):
    """Test-only helper that always returns zero torque."""

    def step(self, state, reference):
        """Return zero torque."""
        return np.zeros(3), StepInfo(status='n/a')


def _scenario(**changes):
    document = {
        'name': 'sim-test',
        'duration_s': 0.8,
        'plant_rate_hz': 1000,
        'initial_state': [0.05, -0.1, 0.2, 0.3, -0.2, 0.1],
        'reference': {
            'roll': {'type': 'step', 'value': 0.3, 'time_s': 0.205},
            'pitch': {'type': 'sine', 'amplitude': 0.2, 'frequency_hz': 1.0},
            'yaw': {'type': 'steps', 'times_s': [0.1, 0.505], 'values': [0.4, -0.2]},
        },
        'controllers': ['flmpc'],
    }
    document.update(changes)
    return parse_scenario(document, '<test scenario>')


def _hand_reference(t):
    """Return the reference of _scenario, typed out again."""
    roll = 0.3 if t >= 0.205 else 0.0
    pitch = 0.2 * math.sin(2 * math.pi * t)
    yaw = -0.2 if t >= 0.505 else (0.4 if t >= 0.1 else 0.0)
    return np.array([roll, pitch, yaw])


def _explicit_rollout(scenario, controller, params, ts, steps_per_ts):
    """Step the plant by hand: measure, control, hold the torque for steps_per_ts steps."""
    plant = QuadrotorPlant(params.replace(**scenario.plant_overrides),
                           x0=scenario.initial_state, max_substep=ts / steps_per_ts)
    noise = scenario.make_noise()
    disturbance = scenario.make_disturbance()
    states, torques, measured = [plant.state], [], []
    for k in range(round(scenario.duration_s / ts)):
        seen = noise.apply(plant.state) if noise.active else plant.state
        torque, _ = controller.step(seen, _hand_reference(k * ts))
        measured.append(seen)
        for _ in range(steps_per_ts):
            push = disturbance.sample() if disturbance.active else np.zeros(3)
            plant.step(torque + push, ts / steps_per_ts)
            states.append(plant.state)
            torques.append(torque)
    return np.array(states), np.array(torques), np.array(measured)


@pytest.mark.parametrize('plant_rate_hz', [1000, 2000])
def test_runner_matches_explicit_rollout(plant_rate_hz):
    scenario = _scenario(
        plant_rate_hz=plant_rate_hz,
        noise={'angle_std_rad': [0.01, 0.02, 0.0], 'rate_std_rad_s': [0.05, 0.0, 0.0],
               'seed': 11},
        disturbance={'torque_nm': [0.01, -0.02, 0.0], 'torque_std_nm': [0.005, 0.0, 0.01],
                     'seed': 12},
        plant_overrides={'ixx': 0.012, 'izz': 0.02})
    steps = plant_rate_hz // 100
    trace = run_closed_loop(scenario, PDTestController(), PARAMS, TS)
    states, torques, measured = _explicit_rollout(scenario, PDTestController(), PARAMS, TS,
                                                  steps)
    n_control = 80
    assert trace.state.shape == (n_control * steps + 1, 6)
    np.testing.assert_allclose(trace.state, states, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trace.torque[:-1], torques, rtol=0, atol=1e-15)
    np.testing.assert_allclose(trace.measured, measured, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trace.t, np.arange(n_control * steps + 1) / plant_rate_hz,
                               rtol=0, atol=1e-12)
    expected_reference = np.array([_hand_reference(t) for t in trace.t])
    np.testing.assert_allclose(trace.reference, expected_reference, rtol=0, atol=1e-15)


def test_torque_is_held_over_each_control_period():
    trace = run_closed_loop(_scenario(), PDTestController(), PARAMS, TS)
    held = trace.torque[:-1].reshape(-1, 10, 3)
    np.testing.assert_array_equal(held, np.repeat(trace.torque_command[:, None, :], 10, axis=1))
    np.testing.assert_array_equal(trace.torque[-1], trace.torque[-2])
    np.testing.assert_array_equal(trace.disturbance, np.zeros_like(trace.disturbance))
    # Without noise the controller sees the true state at each control instant.
    np.testing.assert_array_equal(trace.measured, trace.state[:-1:10])


def test_step_info_is_recorded():
    controller = PDTestController()
    controller.failures = 5                  # left over from before: not this run's
    trace = run_closed_loop(_scenario(), controller, PARAMS, TS)
    calls = np.arange(80)
    assert controller.resets == 1
    np.testing.assert_allclose(trace.t_control, calls * TS, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(trace.iterations, calls)
    np.testing.assert_allclose(trace.qp_time_s, 1e-6 * calls)
    np.testing.assert_array_equal(trace.cost, calls.astype(float) ** 2)
    np.testing.assert_array_equal(trace.fallback, calls % 7 == 0)
    np.testing.assert_array_equal(trace.guard_active, calls % 2 == 1)
    assert list(trace.status) == [f'call {k}' for k in calls]
    assert trace.failures == int(np.count_nonzero(calls % 7 == 0))
    assert np.all(trace.step_time_s > 0.0)
    assert trace.scenario == 'sim-test'
    assert trace.controller == 'pd-test'


def test_constant_disturbance_matches_rigid_body_closed_form():
    """Zero control, constant roll torque d from rest: p = d t / Ix, phi = d t^2 / (2 Ix)."""
    d, ixx = 0.002, 0.0123
    scenario = _scenario(initial_state=[0.0] * 6, duration_s=0.5,
                         disturbance={'torque_nm': [d, 0.0, 0.0]},
                         plant_overrides={'ixx': ixx})
    trace = run_closed_loop(scenario, ZeroController(), PARAMS, TS)
    np.testing.assert_allclose(trace.state[:, 3], d * trace.t / ixx, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(trace.state[:, 0], d * trace.t ** 2 / (2 * ixx), rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(trace.state[:, [1, 2, 4, 5]], 0.0, atol=1e-15)
    np.testing.assert_array_equal(trace.torque, np.zeros_like(trace.torque))
    np.testing.assert_array_equal(trace.disturbance, np.tile([d, 0.0, 0.0], (len(trace.t), 1)))


def test_duration_not_a_multiple_of_ts_is_covered():
    trace = run_closed_loop(_scenario(duration_s=0.105), ZeroController(), PARAMS, TS)
    assert len(trace.t_control) == 11
    assert trace.t[-1] == pytest.approx(0.11)


@pytest.mark.parametrize('rate, ts, steps', [(1000, 0.01, 10), (1500, 0.01, 15),
                                             (2000, 0.005, 10), (1000, 0.001, 1)])
def test_plant_steps_per_control_step(rate, ts, steps):
    assert plant_steps_per_control_step(rate, ts) == steps


@pytest.mark.parametrize('rate, ts, message', [
    (1000, 0.0015, 'whole number'),
    (1250, 0.0013, 'whole number'),
    (999, 0.01, '1000'),
    (500, 0.01, '1000'),
    (float('nan'), 0.01, 'plant_rate_hz'),
    (1000, 0.0, 'ts'),
    (1000, float('inf'), 'ts'),
])
def test_bad_rates_raise(rate, ts, message):
    with pytest.raises(ValueError, match=message):
        plant_steps_per_control_step(rate, ts)


def test_runner_rejects_slow_plant():
    with pytest.raises(ValueError, match='plant_rate_hz'):
        run_closed_loop(_scenario(plant_rate_hz=500), ZeroController(), PARAMS, TS)


def test_runner_reports_where_a_controller_breaks():
    class Broken(ZeroController):
        def step(self, state, reference):
            return np.array([np.nan, 0.0, 0.0]), StepInfo()

    with pytest.raises(ValueError, match=r'sim-test / pd-test: at t=0\.000 s: torque'):
        run_closed_loop(_scenario(), Broken(), PARAMS, TS)


def test_noise_layer_is_seeded_and_has_its_std():
    angle_std, rate_std = [0.01, 0.02, 0.03], [0.1, 0.0, 0.2]
    samples = 40000
    noise = MeasurementNoise(angle_std, rate_std, seed=5)
    x = np.array([0.1, -0.2, 0.3, 1.0, -1.0, 0.5])
    drawn = np.array([noise.apply(x) for _ in range(samples)]) - x
    std = np.concatenate((angle_std, rate_std))
    measured_std = drawn.std(axis=0)
    # The sample std has relative spread 1/sqrt(2n) = 0.35 %; 3 % is far outside chance.
    np.testing.assert_allclose(measured_std[std > 0], std[std > 0], rtol=0.03)
    np.testing.assert_array_equal(drawn[:, std == 0], 0.0)
    assert np.all(np.abs(drawn.mean(axis=0)) <= 5 * std / math.sqrt(samples) + 1e-300)
    # Independent axes: correlations near 0.
    corr = np.corrcoef(drawn[:, std > 0].T)
    assert np.max(np.abs(corr - np.eye(len(corr)))) < 0.03
    np.testing.assert_array_equal(x, [0.1, -0.2, 0.3, 1.0, -1.0, 0.5])   # input untouched


def test_noise_layer_repeats_with_seed():
    first = MeasurementNoise([0.01] * 3, [0.0] * 3, seed=1)
    second = MeasurementNoise([0.01] * 3, [0.0] * 3, seed=1)
    other = MeasurementNoise([0.01] * 3, [0.0] * 3, seed=2)
    a = [first.apply(np.zeros(6)) for _ in range(5)]
    b = [second.apply(np.zeros(6)) for _ in range(5)]
    c = [other.apply(np.zeros(6)) for _ in range(5)]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    first.reset()
    np.testing.assert_array_equal([first.apply(np.zeros(6)) for _ in range(5)], a)


def test_disturbance_layer_statistics():
    constant, std = np.array([0.01, -0.02, 0.0]), np.array([0.005, 0.0, 0.01])
    layer = TorqueDisturbance(constant, std, seed=3)
    drawn = np.array([layer.sample() for _ in range(40000)])
    np.testing.assert_allclose(drawn.mean(axis=0), constant, atol=5 * 0.01 / 200)
    np.testing.assert_allclose(drawn.std(axis=0)[std > 0], std[std > 0], rtol=0.03)
    np.testing.assert_array_equal(drawn[:, 1], -0.02)
    again = TorqueDisturbance(constant, std, seed=3)
    np.testing.assert_array_equal([again.sample() for _ in range(3)], drawn[:3])


@pytest.mark.parametrize('make', [
    lambda: MeasurementNoise([0.01, -0.01, 0.0], [0, 0, 0]),
    lambda: MeasurementNoise([0.01, 0.01], [0, 0, 0]),
    lambda: MeasurementNoise([0.01] * 3, [0, 0, float('nan')]),
    lambda: TorqueDisturbance([0, 0, 0], [0, -1, 0]),
    lambda: TorqueDisturbance([0, float('inf'), 0], [0, 0, 0]),
])
def test_layers_reject_bad_settings(make):
    with pytest.raises(ValueError):
        make()


def test_noise_rejects_wrong_state_size():
    with pytest.raises(ValueError, match='6 entries'):
        MeasurementNoise().apply(np.zeros(4))
