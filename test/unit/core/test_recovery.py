"""
Recovery from any attitude and spin (controllers/recovery.py, bench/envelope.py).

- An attitude has no turns: the same state with whole turns added to roll, pitch or yaw,
  or written with pitch beyond 90 deg, gives the same torques.
- From a spin of 200 rad/s the vehicle is stopped and brought back the short way (at
  most a half turn after the spin is stopped), not by unwinding the turns it made.
- The envelope with fixed seeds: every controller recovers from random attitudes and
  spins within the bound |I omega_0| / U_max + pi / omega_max + 1.5 s, with finite
  outputs within their bounds (flmpc_rate: rate targets within the rate bounds).
- The supervisor: it never engages in the paper's cases, the mismatch family or the
  harshest cells of the autopilot matrix; it enters on a streak of QP failures, warns
  once per entry (``entered_recovery``), and hands back without a torque jump.
"""

import math

from flmpc_ros.bench import autopilot as bench_autopilot
from flmpc_ros.bench import envelope
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller, RecoverySupervisor
from flmpc_ros.core.controllers.base import canonical_attitude
from flmpc_ros.core.controllers.recovery import attitude_error, RecoveryLaw, rotation_angle
from flmpc_ros.core.model import euler_to_rotation, QuadrotorPlant
from flmpc_ros.sim.autopilot import DelayLine, run_autopilot_loop
from flmpc_ros.sim.scenario import builtin_scenario_path, expand_family, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()
TS = SETTINGS['ts']
TORQUE_NAMES = ('flmpc', 'lmpc', 'ampc', 'cascaded')


def settings_for(name, **overrides):
    return SETTINGS.updated({'controller_type': name, **overrides})


def fly(controller, x0, steps, reference=(0.0, 0.0, 0.0)):
    """Fly the torque plant at 1 kHz; return states (steps + 1, 6), torques, StepInfos."""
    plant = QuadrotorPlant(QUAD, x0)
    states, torques, infos = [plant.state], [], []
    for _ in range(steps):
        torque, info = controller.step(states[-1], np.array(reference))
        plant.step_many(torque, 1e-3, int(round(TS / 1e-3)))
        states.append(plant.state)
        torques.append(torque)
        infos.append(info)
    return np.array(states), np.array(torques), infos


# ----- shortest rotations ---------------------------------------------------------------

def test_canonical_attitude_is_the_same_rotation_and_leaves_canonical_angles_alone():
    rng = np.random.default_rng(3)
    for _ in range(200):
        angles = rng.uniform(-40.0, 40.0, 3)
        canonical = canonical_attitude(*angles)
        assert -math.pi <= canonical[0] <= math.pi and -math.pi <= canonical[2] <= math.pi
        assert -math.pi / 2 <= canonical[1] <= math.pi / 2
        difference = euler_to_rotation(canonical).inv() * euler_to_rotation(angles)
        assert difference.magnitude() < 1e-9
        assert canonical_attitude(*canonical) == canonical  # bit for bit
    assert canonical_attitude(0.3, -1.2, 2.5) == (0.3, -1.2, 2.5)


def test_the_attitude_error_is_the_shortest_body_frame_rotation():
    rng = np.random.default_rng(4)
    for _ in range(50):
        a, b = rng.uniform(-4.0, 4.0, 3), rng.uniform(-4.0, 4.0, 3)
        error = attitude_error(a, b)
        expected = euler_to_rotation(a).inv() * euler_to_rotation(b)
        assert error[3] >= 0.0
        assert np.allclose(np.abs(np.dot(error, expected.as_quat())), 1.0)
        assert rotation_angle(error) == pytest.approx(expected.magnitude(), abs=1e-9)


@pytest.mark.parametrize('name', TORQUE_NAMES + ('flmpc_rate',))
def test_turns_before_a_state_do_not_change_the_torques_after_it(name):
    """The same states with whole turns (or pitch beyond 90 deg) give the same torques."""
    settings = settings_for(name, **{'recovery.enabled': False})
    states, _, _ = fly(make_controller(name, settings, QUAD),
                       [0.4, -0.3, 2.9, 0.5, -0.4, 0.6], 120, reference=(0.1, 0.2, -2.8))
    states = states[:-1]
    shifted = states.copy()
    shifted[:, 0] += 2.0 * math.pi * 3
    shifted[:, 1] -= 2.0 * math.pi * 2
    shifted[:, 2] += 2.0 * math.pi * 5
    mapped = states.copy()  # the same attitude with pitch beyond 90 deg
    mapped[:, 0] += math.pi
    mapped[:, 1] = math.pi - mapped[:, 1]
    mapped[:, 2] -= math.pi
    runs = []
    for sequence in (states, shifted, mapped):
        controller = make_controller(name, settings, QUAD)
        runs.append(np.array([controller.step(x, np.array([0.1, 0.2, -2.8]))[0]
                              for x in sequence]))
    assert np.max(np.abs(runs[0])) > 0.05  # the sequence does move the vehicle
    # the same to rounding: the angles differ by ~1e-15 after the turns are taken off, which
    # the QP solvers' tolerances may carry to ~1e-6 N*m; an unwound turn would be ~1 N*m
    np.testing.assert_allclose(runs[1], runs[0], rtol=0.0, atol=1e-5)
    np.testing.assert_allclose(runs[2], runs[0], rtol=0.0, atol=1e-5)


@pytest.mark.parametrize('name', ('flmpc', 'lmpc', 'ampc'))
@pytest.mark.parametrize('spin', ([200.0, 0.0, 0.0], [0.0, 100.0, 0.0]))
def test_a_spin_is_stopped_and_the_rest_is_at_most_a_half_turn(name, spin):
    states, torques, infos = fly(make_controller(name, settings_for(name), QUAD),
                                 [0.0, 0.0, 0.0, *spin], 600)
    speed = np.linalg.norm(states[:, 3:6], axis=1)
    stopped = int(np.argmax(speed <= SETTINGS['rate_max'][0]))
    assert stopped > 0
    # the rotation after the stop: the path length, at least the net rotation
    path = np.sum(0.5 * (speed[stopped:-1] + speed[stopped + 1:])) * TS
    assert path <= math.pi
    end = Rotation.from_euler('ZYX', states[-1, [2, 1, 0]])
    assert end.magnitude() < envelope.ANGLE_TOLERANCE_RAD
    assert speed[-1] < envelope.RATE_TOLERANCE_RAD_S
    assert infos[0].entered_recovery and infos[0].mode == 'recovery'
    assert infos[-1].mode == name and infos[-1].recovery_entries == 1
    assert sum(info.entered_recovery for info in infos) == 1  # warned once
    assert infos[-1].recovery_time_s == pytest.approx(
        TS * sum(info.mode == 'recovery' for info in infos))
    assert np.all(np.abs(torques) <= 1.0 + 1e-12)


# ----- the envelope with fixed seeds ----------------------------------------------------

def assert_cell_recovers(name, rate_radius, count, seed):
    settings = settings_for(name)
    starts = envelope.initial_states(count, rate_radius, seed)
    bounds = [envelope.bound_time_s(x0, QUAD, settings) for x0 in starts]
    runs = envelope.run_cell(name, settings, QUAD, starts, duration_s=max(bounds) + 0.5)
    for run in runs:
        where = f'{name} from {np.round(run.x0, 3).tolist()}'
        assert run.outputs_finite and run.outputs_within_bounds, where
        assert run.recovered, where
        assert run.recovery_time_s <= run.bound_s, where


@pytest.mark.parametrize('rate_radius', (0.0, 20.0, 50.0, 100.0, 200.0))
def test_flmpc_recovers_from_random_attitudes_and_spins_within_the_bound(rate_radius):
    assert_cell_recovers('flmpc', rate_radius, 4, seed=11)


@pytest.mark.parametrize('name', ('lmpc', 'ampc', 'cascaded'))
def test_the_baselines_recover_from_random_spins_within_the_bound(name):
    assert_cell_recovers(name, 200.0, 2, seed=12)


def test_flmpc_rate_brings_the_autopilot_vehicle_back_with_rate_targets_within_the_bound():
    assert_cell_recovers('flmpc_rate', 100.0, 2, seed=13)


def test_the_bound_is_the_stop_time_plus_a_half_turn_plus_margin():
    x0 = [0.0, 0.0, 0.0, 200.0, 0.0, 0.0]
    stop = 200.0 * QUAD.ixx / 1.0
    assert envelope.bound_time_s(x0, QUAD, SETTINGS) == pytest.approx(
        stop + math.pi / 1.5 + 1.5)


def test_recovery_time_is_when_the_run_stays_inside_to_the_end():
    t = np.arange(5) * 0.1
    states = np.zeros((5, 6))
    states[1, 0] = 0.05           # out at 0.1 s, in from 0.2 s
    assert envelope.recovery_time(t, states, np.zeros(3)) == pytest.approx(0.2)
    states[4, 5] = 0.1            # out at the end: not recovered
    assert math.isnan(envelope.recovery_time(t, states, np.zeros(3)))


# ----- the supervisor -------------------------------------------------------------------

@pytest.mark.parametrize('case', (1, 2, 3))
@pytest.mark.parametrize('name', TORQUE_NAMES)
def test_the_supervisor_never_engages_in_the_paper_cases(case, name):
    controller = make_controller(name, settings_for(name), QUAD)
    assert isinstance(controller, RecoverySupervisor)
    trace = run_closed_loop(load_scenario(builtin_scenario_path(case)), controller, QUAD, TS)
    assert controller.entries == 0 and controller.recovery_time_s == 0.0
    assert 'recovery' not in set(trace.status)


def test_the_supervisor_never_engages_in_the_mismatch_family():
    """Every controller at the family's extreme inertia scales, where the rates peak."""
    family = load_scenario(builtin_scenario_path('mismatch_family'))
    for variant, scale, run in expand_family(family, QUAD):
        if scale not in (min(family.family.scales), max(family.family.scales)):
            continue
        for name in TORQUE_NAMES:
            controller = make_controller(name, settings_for(name), QUAD)
            run_closed_loop(run, controller, QUAD, TS)
            assert controller.entries == 0, (variant, scale, name)


def test_the_supervisor_never_engages_in_the_harshest_autopilot_cells(monkeypatch):
    """flmpc_rate behind the PX4 rate PID, 100 ms latency, 25 Hz telemetry, each scenario."""
    built = []

    def recording(name, settings, quad):
        built.append(make_controller(name, settings, quad))
        return built[-1]
    monkeypatch.setattr(bench_autopilot, 'make_controller', recording)
    for scenario in bench_autopilot.SCENARIOS:
        cell = bench_autopilot.Cell('px4_pid', 0.0, 0.1, 25.0, scenario)
        bench_autopilot.run_cell(cell, 'flmpc_rate', duration_s=3.0)
    assert len(built) == len(bench_autopilot.SCENARIOS)
    assert all(controller.entries == 0 for controller in built)


def test_soft_bound_solutions_in_a_row_do_not_enter_recovery(monkeypatch):
    """
    Case 2 behind PX4-like loops with 40 ms motors: ten and more soft-bound QPs in a row.

    The rates overshoot the backed-off bounds early in the step, so the hard QP has no
    solution and its soft-bound twin plans instead, step after step; that is the law
    coping, not failing. The supervisor stays out, and each run meets the acceptance
    (final error < 0.02 rad, <= 3 crossings per axis, no rate over its bound by 1 %).
    """
    built = []

    def recording(name, settings, quad):
        built.append(make_controller(name, settings, quad))
        return built[-1]
    monkeypatch.setattr(bench_autopilot, 'make_controller', recording)
    softened, supervised_step = [], RecoverySupervisor.step

    def counting(self, state, reference):
        torque, info = supervised_step(self, state, reference)
        softened.append(info.fallback_used and not info.no_solution)
        return torque, info
    monkeypatch.setattr(RecoverySupervisor, 'step', counting)
    for yaw_time, latency in ((0.6, 0.0), (0.3, 0.0), (0.1, 0.05)):
        cell = bench_autopilot.Cell('px4_like', 0.0, latency, 50.0, 'case2', yaw_time, 0.04)
        softened.clear()
        row = bench_autopilot.run_cell(cell, 'flmpc_rate')
        longest, run = 0, 0
        for soft in softened:
            run = run + 1 if soft else 0
            longest = max(longest, run)
        assert longest >= SETTINGS['recovery.failure_streak'], (cell, longest)
        assert built[-1].entries == 0, cell
        assert row['final_error_rad'] < bench_autopilot.FINAL_BAND_RAD, (cell, row)
        assert max(row['crossings'].values()) <= bench_autopilot.MAX_CROSSINGS, (cell, row)
        assert row['max_rate_ratio'] <= 1.01, (cell, row)


@pytest.mark.parametrize('latency_s', (0.03, 0.05))
def test_a_yaw_turn_the_recovery_law_flies_behind_a_slow_yaw_loop_does_not_ring(latency_s):
    """
    Yaw 0.5 -> 3.4 rad (wrapped: -2.88), behind a PX4-like loop with a 0.3 s yaw loop.

    The 2.9 rad turn is beyond ``attitude_entry_rad``: the recovery law flies it. Its yaw
    gain held to flmpc_rate's outer-loop speed (1 / reference_time), the turn ends within
    0.02 rad in 8 s with at most 3 crossings.
    """
    cell = bench_autopilot.Cell('px4_like', 0.0, latency_s, 50.0, 'yaw_wrap', 0.3, 0.03)
    settings = bench_autopilot.identified_settings(cell, bench_autopilot.autopilot_settings())
    x0 = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    setpoint = np.array([0.0, 0.0, math.pi - (math.pi - 3.4) % (2.0 * math.pi)])
    vehicle = bench_autopilot.make_vehicle(cell, QUAD, x0, settings)
    controller = make_controller('flmpc_rate', settings, QUAD)
    caps = controller._gain_cap()
    np.testing.assert_allclose(caps, 1.0 / controller.reference_time)
    assert caps[2] < settings['recovery.attitude_p'][2]  # the cap binds on yaw
    result = run_autopilot_loop(controller, vehicle, setpoint, 8.0, ts=settings['ts'],
                                telemetry_hz=50.0, downlink=DelayLine(latency_s, 0.01, seed=3),
                                uplink=DelayLine(latency_s, 0.01, seed=4),
                                link_delay_s=latency_s)
    row = bench_autopilot.measure(result, x0, setpoint, settings['rate_max'])
    assert controller.entries >= 1
    assert row['final_error_rad'] < bench_autopilot.FINAL_BAND_RAD, row
    assert max(row['crossings'].values()) <= bench_autopilot.MAX_CROSSINGS, row
    assert row['max_rate_ratio'] <= 1.01, row


def test_the_recovery_law_caps_its_attitude_gains_where_asked():
    law = RecoveryLaw(SETTINGS, QUAD, [-1.5] * 3, [1.5] * 3)
    small = (0.0, 0.0, 0.1)  # a small yaw error: no rate bound binds
    free = law.rate_setpoint((0.0, 0.0, 0.0), small)
    capped = law.rate_setpoint((0.0, 0.0, 0.0), small, [10.0, 10.0, 1.0])
    gain = SETTINGS['recovery.attitude_p'][2]
    assert free[2] == pytest.approx(2.0 * gain * math.sin(0.05))
    assert capped[2] == pytest.approx(2.0 * 1.0 * math.sin(0.05))
    assert capped[:2] == pytest.approx(free[:2])


def test_a_streak_of_qp_failures_enters_recovery_and_the_vehicle_is_brought_back():
    # an iteration limit of 1 fails the QPs of case 2's steps (and their soft-bound twin's)
    settings = settings_for('flmpc', **{'daqp.iter_limit': 1})
    controller = make_controller('flmpc', settings, QUAD)
    states, torques, infos = fly(controller, np.zeros(6), 400, reference=(0.2, 0.8, 1.3))
    streak = settings['recovery.failure_streak']
    assert all(info.fallback_used for info in infos[:streak])
    assert infos[streak].entered_recovery and infos[streak].mode == 'recovery'
    assert controller.entries >= 1
    assert np.all(np.isfinite(torques)) and np.all(np.abs(torques) <= 1.0)


@pytest.mark.parametrize('name', ('flmpc', 'lmpc', 'ampc', 'flmpc_rate'))
@pytest.mark.parametrize('state', (
    [0.1, math.radians(90.0), 0.2, 0.3, -0.2, 0.1],     # the singular pitch
    [0.1, math.radians(180.0), 0.2, 0.3, -0.2, 0.1],    # inverted, pitch written beyond 90
    [0.1, 0.2, 0.3, 1e200, -1e200, 1e200],              # absurd, finite rates
    [0.1, 0.2, 0.3, 3.0, -3.0, 3.0]))                   # beyond the bounds, QP infeasible
def test_states_the_law_cannot_fly_give_finite_bounded_outputs(name, state):
    controller = make_controller(name, settings_for(name), QUAD)
    with np.errstate(all='raise'):
        torque, info = controller.step(state, np.array([0.2, 0.8, 1.3]))
    assert np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= 1.0)
    assert np.all(np.isfinite(info.predicted_rates))
    if name == 'flmpc_rate' or info.mode == 'recovery':  # rate targets: within the bounds
        assert np.all(np.abs(info.predicted_rates) <= 1.5 + 1e-12)
    assert np.all(np.isfinite(info.predicted_attitude))


@pytest.mark.parametrize('name', ('flmpc', 'lmpc', 'ampc'))
def test_the_hand_back_has_no_torque_jump_beyond_the_slew_limit(name):
    settings = settings_for(name)
    states, torques, infos = fly(make_controller(name, settings, QUAD),
                                 [2.5, 0.3, -1.0, 30.0, -20.0, 10.0], 500)
    modes = [info.mode for info in infos]
    first = modes.index(name)
    assert first > 0 and modes[first - 1] == 'recovery'
    slew = settings['recovery.handback_torque_slew_nm_s'] * TS
    blend = int(round(settings['recovery.handback_blend_s'] / TS))
    steps = np.abs(np.diff(torques[first - 1:first + blend], axis=0))
    assert np.all(steps <= slew + 1e-12)
    assert 'recovery' not in modes[first:]  # hysteresis: no chattering back


def test_the_supervisor_has_the_inner_controllers_interface():
    controller = make_controller('flmpc', SETTINGS, QUAD)
    assert controller.name == 'flmpc' and controller.failures == 0
    assert hasattr(controller, 'seed') and not hasattr(
        make_controller('cascaded', settings_for('cascaded'), QUAD), 'seed')
    controller.prev_state = None  # attributes it does not own are the inner controller's
    assert controller.inner.prev_state is None
    unsupervised = make_controller('flmpc', settings_for('flmpc', **{'recovery.enabled': False}),
                                   QUAD)
    assert not isinstance(unsupervised, RecoverySupervisor)
    _, info = controller.step(np.zeros(6), np.zeros(3))
    assert info.mode == 'flmpc' and info.recovery_entries == 0 and not info.entered_recovery
    with pytest.raises(ValueError, match='non-finite'):
        controller.step([math.nan] * 6, np.zeros(3))


def test_hand_back_region_must_lie_inside_the_entry_region():
    with pytest.raises(ValueError, match='pitch_handback_deg'):
        SETTINGS.updated({'recovery.pitch_handback_deg': 85.0})
    with pytest.raises(ValueError, match='rate_handback_factor'):
        SETTINGS.updated({'recovery.rate_handback_factor': 3.5})
    with pytest.raises(ValueError, match='handback_attitude_error_rad'):
        SETTINGS.updated({'recovery.handback_attitude_error_rad': 2.5})


def test_a_turn_larger_than_the_entry_rotation_is_flown_by_the_recovery_law():
    settings = settings_for('flmpc')
    controller = make_controller('flmpc', settings, QUAD)
    _, info = controller.step(np.zeros(6), np.array([0.0, 0.0, 1.9]))
    assert info.mode == 'flmpc'
    _, info = controller.step(np.zeros(6), np.array([0.0, 0.0, 2.1]))
    assert info.mode == 'recovery' and info.entered_recovery


def test_a_reset_mid_recovery_keeps_the_recovery_law_in_charge():
    controller = make_controller('flmpc', SETTINGS, QUAD)
    _, info = controller.step([0.0, 0.0, 0.0, 20.0, 0.0, 0.0], np.zeros(3))
    assert info.mode == 'recovery'
    controller.reset()  # as the node does after a stale state
    _, info = controller.step([0.1, 0.0, 0.0, 1.2, 0.0, 0.0], np.zeros(3))
    assert info.mode == 'recovery' and not info.entered_recovery and controller.entries == 1


def test_a_late_state_stream_defers_the_hand_back_and_the_recovery_law_holds_the_vehicle():
    """A state older than handback_max_state_age_s restarts the dwell; a fresh stream ends it."""
    settings = settings_for('flmpc')
    max_age = settings['recovery.handback_max_state_age_s']
    dwell = int(math.ceil(settings['recovery.handback_dwell_s'] / TS - 1e-9))
    controller = make_controller('flmpc', settings, QUAD)
    controller.note_state_age(2.0 * max_age)
    states, _, infos = fly(controller, [2.5, 0.3, -1.0, 30.0, -20.0, 10.0], 500)
    assert all(info.mode == 'recovery' for info in infos)
    assert rotation_angle(attitude_error(states[-1, :3], np.zeros(3))) < 0.02
    assert np.all(np.abs(states[-1, 3:]) < 0.05)  # the recovery law alone brings it back
    # one late state inside a fresh stream restarts the dwell
    modes = []
    for step in range(3 * dwell):
        controller.note_state_age(2.0 * max_age if step == dwell // 2 else 0.5 * max_age)
        _, info = controller.step(states[-1], np.zeros(3))
        modes.append(info.mode)
    # the dwell's last step is still the recovery law's; the next is FLMPC's
    assert modes.index('flmpc') == dwell // 2 + 1 + dwell
