"""
The cascaded PX4-style baseline: its attitude law by hand, and its case-2 response.

The attitude -> rate-setpoint law is checked against the quaternion law of PX4
mc_att_control (AttitudeControl::update) worked out by hand for a level vehicle:

- the desired attitude Rz(psi) Rx(phi) (Z-Y-X, pitch 0) tilts the thrust axis by phi about
  the horizontal axis a = (cos psi, sin psi, 0), so the reduced (tilt-only) attitude is
  q_red = (a sin(phi/2), cos(phi/2)) and the rest is a pure yaw psi;
- the yaw is blended in with the weight w = K_yaw / K_roll: q_d' = q_red (0, 0, sin(w psi/2),
  cos(w psi/2));
- from level, the error quaternion is q_d' itself, and the rate setpoint is
  2 imag(q_e) * (K_roll, K_pitch, K_roll) (PX4 divides K_yaw by w: the yaw gain is K_roll).

Multiplying out q_red (0, 0, s_w, c_w) with s = sin(phi/2), c = cos(phi/2),
s_w = sin(w psi/2), c_w = cos(w psi/2) gives
imag(q_e) = (s cos(psi - w psi/2), s sin(psi - w psi/2), c s_w).
"""

import math

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import cascaded, make_controller
from flmpc_ros.core.controllers.cascaded import attitude_rate_setpoint
from flmpc_ros.core.model import euler_to_rotation
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

PX4_GAINS = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P (the shipped attitude_p)
LEVEL = euler_to_rotation((0.0, 0.0, 0.0))
AXES = ('roll', 'pitch', 'yaw')
# this package's documented case-2 figures for the baseline (README, Result table)
DOCUMENTED_SETTLING_S = {'roll': 1.75, 'pitch': 0.91, 'yaw': 1.37}
DOCUMENTED_PITCH_OVERSHOOT_PCT = 5.16
BAND = 0.05  # +-5 %: a change of the law or the gains moves them further


def hand_rate_setpoint(roll, yaw, gains):
    """Rate setpoint from level to Rz(yaw) Rx(roll), as the module docstring derives it."""
    k_roll, k_pitch, k_yaw = gains
    w = k_yaw / k_roll
    s, c = math.sin(roll / 2), math.cos(roll / 2)
    s_w = math.sin(w * yaw / 2)
    rest = yaw - w * yaw / 2
    return 2.0 * np.array([s * math.cos(rest) * k_roll, s * math.sin(rest) * k_pitch,
                           c * s_w * k_roll])


def test_pure_yaw_error_gives_the_yaw_gain_times_the_error():
    # a small yaw error e: 2 sin(w e / 2) K_roll ~ K_yaw e, about body z, positive
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((0.0, 0.0, 0.4)), PX4_GAINS)
    np.testing.assert_allclose(rate, [0.0, 0.0, 2 * math.sin(2.8 / 6.5 * 0.2) * 6.5],
                               atol=1e-12)
    assert rate[2] == pytest.approx(2.8 * 0.4, rel=0.01)
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((0.0, 0.0, -0.4)), PX4_GAINS)
    assert rate[2] < 0.0


@pytest.mark.parametrize('roll, pitch, expected_axis', [(0.1, 0.0, 0), (0.0, -0.2, 1)])
def test_pure_tilt_error_gives_the_tilt_gain_times_the_error(roll, pitch, expected_axis):
    angle = roll + pitch
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((roll, pitch, 0.0)), PX4_GAINS)
    expected = np.zeros(3)
    expected[expected_axis] = 2 * math.sin(angle / 2) * PX4_GAINS[expected_axis]
    np.testing.assert_allclose(rate, expected, atol=1e-12)


@pytest.mark.parametrize('roll, yaw', [(0.3, 0.6), (-0.5, 1.2), (0.2, -0.9)])
def test_tilt_and_yaw_error_match_the_hand_computed_px4_law(roll, yaw):
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((roll, 0.0, yaw)), PX4_GAINS)
    np.testing.assert_allclose(rate, hand_rate_setpoint(roll, yaw, PX4_GAINS), atol=1e-12)


def test_worked_example_in_numbers():
    # roll 0.3, yaw 0.6: w = 0.430769, psi - w psi / 2 = 0.470769, sin(0.15) = 0.149438,
    # cos(0.15) = 0.988771, sin(w 0.3) = 0.128871
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((0.3, 0.0, 0.6)), PX4_GAINS)
    np.testing.assert_allclose(rate, [1.731369, 0.881152, 1.656516], atol=5e-6)


def test_a_zero_roll_gain_blends_no_yaw_in():
    # K_roll = 0: the yaw weight is 0, so only the tilt is corrected: from level to
    # Rz(psi) Ry(theta) the tilt axis is (-sin psi, cos psi, 0) and the error quaternion
    # is the tilt itself, 2 imag(q_e) = 2 sin(theta/2) (-sin psi, cos psi, 0)
    gains, pitch, yaw = (0.0, 6.5, 2.8), 0.3, 0.7
    rate = attitude_rate_setpoint(LEVEL, euler_to_rotation((0.0, pitch, yaw)), gains)
    np.testing.assert_allclose(
        rate, [0.0, 2.0 * math.sin(pitch / 2) * math.cos(yaw) * 6.5, 0.0], atol=1e-12)


@pytest.mark.parametrize('yaw, yaw_setpoint', [(-3.0, 3.0), (3.0, -3.0), (2.5, -2.0)])
def test_a_yaw_error_across_pi_is_taken_the_short_way(yaw, yaw_setpoint):
    # the error quaternion and -q are the same rotation: the law takes the one below pi
    error = math.remainder(yaw_setpoint - yaw, 2.0 * math.pi)
    rate = attitude_rate_setpoint(euler_to_rotation((0.0, 0.0, yaw)),
                                  euler_to_rotation((0.0, 0.0, yaw_setpoint)), PX4_GAINS)
    w = PX4_GAINS[2] / PX4_GAINS[0]
    np.testing.assert_allclose(rate, [0.0, 0.0, 2 * math.sin(w * error / 2) * PX4_GAINS[0]],
                               atol=1e-12)


@pytest.mark.parametrize('setpoint_euler', [(2.5, 0.0, 2.5), (2.0, 0.5, 3.0), (2.8, 0.3, -2.9)])
def test_full_yaw_weight_is_the_p_law_on_the_whole_error_the_short_way(setpoint_euler):
    # K_yaw = K_roll: the yaw weight is 1, the blended setpoint is the setpoint itself, and
    # from level the rate setpoint is 2 K imag(q) of its quaternion with w >= 0: the error
    # rotation of at most pi (these large errors give w < 0 in the product the law forms)
    gains = (6.5, 6.5, 6.5)
    setpoint = euler_to_rotation(setpoint_euler)
    short_way = setpoint.as_quat(canonical=True)
    np.testing.assert_allclose(attitude_rate_setpoint(LEVEL, setpoint, gains),
                               2.0 * 6.5 * short_way[:3], atol=1e-12)


def test_q_and_minus_q_give_the_same_rate_setpoint():
    # a quaternion and its negative are one attitude; the law must not see the difference
    attitude = euler_to_rotation((0.1, -0.2, 0.3))
    setpoint = euler_to_rotation((0.3, 0.1, 0.9))
    expected = attitude_rate_setpoint(attitude, setpoint, PX4_GAINS)
    flipped_attitude = Rotation.from_quat(-attitude.as_quat())
    flipped_setpoint = Rotation.from_quat(-setpoint.as_quat())
    for a, s in ((flipped_attitude, setpoint), (attitude, flipped_setpoint),
                 (flipped_attitude, flipped_setpoint)):
        np.testing.assert_allclose(attitude_rate_setpoint(a, s, PX4_GAINS), expected,
                                   atol=1e-12)


def cascaded_controller(**overrides):
    settings = load_controller_settings(overrides={'controller_type': 'cascaded', **overrides})
    return make_controller('cascaded', settings, load_quadrotor_params()), settings


@pytest.mark.parametrize('rate_error', [-0.5, 0.5])
def test_the_integrator_unwinds_but_does_not_wind_up_while_saturated(rate_error):
    # torque_max 0.1 N*m and an integrator at 0.3 N*m: the roll torque is at its upper bound.
    # A roll rate error that pushes further up (> 0) leaves the integrator as it is; one
    # that pulls back (< 0) integrates: rate_i * error * ts
    controller, settings = cascaded_controller(torque_max=[0.1, 0.1, 0.1])
    controller.rate_pid.integrator = np.array([0.3, 0.0, 0.0])
    state = [0.0, 0.0, 0.0, -rate_error, 0.0, 0.0]  # the rate setpoint is 0: level, held
    torque, _ = controller.step(state, [0.0, 0.0, 0.0])
    assert torque[0] == 0.1
    rate_i, ts = settings['cascaded.rate_i'][0], settings['ts']
    expected = 0.3 + (rate_i * rate_error * ts if rate_error < 0 else 0.0)
    assert controller.rate_pid.integrator[0] == pytest.approx(expected, abs=1e-15)


def test_step_time_is_the_clock_difference(monkeypatch):
    controller, _ = cascaded_controller()
    readings = iter([10.0, 10.25])
    monkeypatch.setattr(cascaded.time, 'perf_counter', lambda: next(readings))
    _, info = controller.step([0.0] * 6, [0.0, 0.0, 0.0])
    assert info.step_time_s == 0.25


def test_the_law_is_the_same_from_any_heading():
    # the rate setpoint is a body quantity: turning both attitudes by one world yaw leaves it
    turn = euler_to_rotation((0.0, 0.0, 2.0))
    attitude = euler_to_rotation((0.1, -0.2, 0.3))
    setpoint = euler_to_rotation((0.3, 0.1, 0.9))
    np.testing.assert_allclose(attitude_rate_setpoint(turn * attitude, turn * setpoint,
                                                      PX4_GAINS),
                               attitude_rate_setpoint(attitude, setpoint, PX4_GAINS),
                               atol=1e-12)


@pytest.fixture(scope='module')
def case2_cascaded():
    """Case 2 on the nonlinear plant with the shipped cascaded gains."""
    settings = load_controller_settings(overrides={'controller_type': 'cascaded'})
    quad = load_quadrotor_params()
    scenario = load_scenario(builtin_scenario_path(2))
    trace = run_closed_loop(scenario, make_controller('cascaded', settings, quad), quad,
                            settings['ts'])
    return trace, compute_metrics(trace, scenario, settings['torque_max'],
                                  settings['rate_max'])


def test_case2_cascaded_converges(case2_cascaded):
    trace, _ = case2_cascaded
    final_error = trace.state[-1, :3] - trace.reference[-1]
    assert np.max(np.abs(final_error)) < 0.01
    assert np.max(np.abs(trace.state[-1, 3:])) < 0.05


def test_case2_cascaded_settling_and_overshoot_in_band(case2_cascaded):
    _, metrics = case2_cascaded
    for axis in AXES:
        assert metrics['settling_time_s'][axis] == pytest.approx(
            DOCUMENTED_SETTLING_S[axis], rel=BAND), axis
    assert metrics['overshoot_pct']['pitch'] == pytest.approx(
        DOCUMENTED_PITCH_OVERSHOOT_PCT, rel=BAND)
    assert metrics['overshoot_pct']['roll'] <= 0.5
    assert metrics['overshoot_pct']['yaw'] <= 0.5
    assert metrics['solver_failures'] == 0


def test_a_fresh_controller_reports_no_qp_and_no_failures():
    # the cascaded baseline solves no QP: StepInfo's QP fields keep their neutral values
    controller, _ = cascaded_controller()
    assert controller.failures == 0
    _, info = controller.step([0.1, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert (info.status, info.iterations, info.qp_time_s, info.cost) == ('n/a', 0, 0.0, 0.0)
    assert not info.guard_active and not info.fallback_used and info.active_constraints == 0
    assert controller.failures == 0


@pytest.mark.parametrize('state, reference, message', [
    ([0.0] * 5, [0.0] * 3, 'state must have 6 entries'),
    ([0.0] * 7, [0.0] * 3, 'state must have 6 entries'),
    ([0.0] * 6, [0.0] * 2, 'reference must have 3 entries'),
    ([0.0] * 6, [0.0] * 4, 'reference must have 3 entries'),
])
def test_a_wrong_size_is_refused_by_name(state, reference, message):
    controller, _ = cascaded_controller()
    with pytest.raises(ValueError, match=message):
        controller.step(state, reference)
