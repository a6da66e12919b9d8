"""
The paper's three cases on the nonlinear plant: the acceptance bounds of the core.

Two kinds of check, kept apart:

- against the paper: each bound is taken from the paper (Table 2 and Section 4.2) or from
  the physical bounds. These are loose (settling within 1.25 x the paper's) and would
  not notice most changes of the controller;
- against this package's own documented case-2 figures (README, "Result" table, from
  ``flmpc-reproduce --case 2``): two-sided bands of +-5 % around each settling time and
  each overshoot that is not zero, and a small absolute cap on those that are. They are
  regression bands, so a change that moves the response (a sign of N, a weight, the
  linearization point of LMPC/AMPC) fails here even when the paper's bounds still pass.
  The runs are deterministic (no noise in case 2).
"""

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import pytest

PAPER_SETTLING_S = {'roll': 0.83, 'pitch': 0.95, 'yaw': 2.07}  # Table 2, FLMPC
AXES = ('roll', 'pitch', 'yaw')
# README "Result" table (flmpc-reproduce --case 2): settling (s) and overshoot (%) per axis
DOCUMENTED_CASE2 = {
    'flmpc': {'settling_time_s': (0.67, 0.88, 2.42), 'overshoot_pct': (0.00, 0.00, 0.00)},
    'lmpc': {'settling_time_s': (2.16, 1.08, 1.83), 'overshoot_pct': (40.61, 0.00, 0.00)},
    'ampc': {'settling_time_s': (2.86, 0.86, 2.72), 'overshoot_pct': (37.51, 0.06, 0.00)},
}
BAND = 0.05  # +-5 % around a documented figure
ZERO_OVERSHOOT_CAP_PCT = 0.5  # a documented 0.00 (or 0.06) % overshoot stays below this


def metrics_for(case, name, **overrides):
    """Run one controller on a shipped case and return its metrics."""
    settings = load_controller_settings(overrides={'controller_type': name, **overrides})
    quad = load_quadrotor_params()
    scenario = load_scenario(builtin_scenario_path(case))
    trace = run_closed_loop(scenario, make_controller(name, settings, quad), quad, settings['ts'])
    return compute_metrics(trace, scenario, settings['torque_max'], settings['rate_max'])


@pytest.fixture(scope='module')
def case2_flmpc():
    """Case 2, FLMPC, paper weights, exact constraints."""
    return metrics_for(2, 'flmpc', constraint_mode='exact')


@pytest.fixture(scope='module')
def case2_lmpc():
    """Case 2, LMPC (linearized at hover), shipped settings."""
    return metrics_for(2, 'lmpc')


@pytest.fixture(scope='module')
def case2_ampc():
    """Case 2, AMPC (re-linearized every step), shipped settings."""
    return metrics_for(2, 'ampc')


def assert_within_documented_band(metrics, name):
    """Settling and overshoot of each axis within the bands around DOCUMENTED_CASE2."""
    documented = DOCUMENTED_CASE2[name]
    for index, axis in enumerate(AXES):
        settling = documented['settling_time_s'][index]
        assert metrics['settling_time_s'][axis] == pytest.approx(settling, rel=BAND), \
            (name, axis, 'settling', metrics['settling_time_s'][axis])
        overshoot = documented['overshoot_pct'][index]
        if overshoot >= 1.0:
            assert metrics['overshoot_pct'][axis] == pytest.approx(overshoot, rel=BAND), \
                (name, axis, 'overshoot', metrics['overshoot_pct'][axis])
        else:
            assert metrics['overshoot_pct'][axis] <= ZERO_OVERSHOOT_CAP_PCT, \
                (name, axis, 'overshoot', metrics['overshoot_pct'][axis])


def test_case2_flmpc_within_documented_band(case2_flmpc):
    """FLMPC case 2: 0.67 / 0.88 / 2.42 s, no overshoot (README), each within +-5 %."""
    assert_within_documented_band(case2_flmpc, 'flmpc')


def test_case2_lmpc_within_documented_band(case2_lmpc):
    """LMPC case 2: 2.16 / 1.08 / 1.83 s and the 40.6 % roll overshoot (README)."""
    assert_within_documented_band(case2_lmpc, 'lmpc')


def test_case2_ampc_within_documented_band(case2_ampc):
    """AMPC case 2: 2.86 / 0.86 / 2.72 s and the 37.5 % roll overshoot (README)."""
    assert_within_documented_band(case2_ampc, 'ampc')


def test_case2_flmpc_settles_within_125_percent_of_paper(case2_flmpc):
    """Settling time of each axis is at most 1.25 x the paper's response time."""
    for axis in AXES:
        assert case2_flmpc['settling_time_s'][axis] <= 1.25 * PAPER_SETTLING_S[axis], axis


def test_case2_flmpc_overshoot_and_bounds(case2_flmpc):
    """Overshoot <= 1 % and no violation of |U| <= 1 N*m, |omega| <= 1.5 rad/s (1 % tol)."""
    for axis in AXES:
        assert case2_flmpc['overshoot_pct'][axis] <= 1.0, axis
    assert case2_flmpc['constraint_violations'] == 0
    assert case2_flmpc['solver_failures'] == 0
    assert max(case2_flmpc['max_abs_rate_rad_s']) <= 1.5 * 1.01
    assert max(case2_flmpc['max_abs_torque_nm']) <= 1.0 * 1.01


def test_case2_lmpc_pitch_shows_coupling(case2_flmpc, case2_lmpc):
    """LMPC, linearized at hover, settles its pitch later than FLMPC (paper: 2.7 vs 0.95 s)."""
    assert case2_lmpc['settling_time_s']['pitch'] > case2_flmpc['settling_time_s']['pitch']


def test_case3_flmpc_rejects_noise():
    """Under 0.01 rad angle noise the error over the second half stays below 10 % of 1 rad."""
    metrics = metrics_for(3, 'flmpc')
    for axis in AXES:
        assert metrics['peak_error_last_half_rad'][axis] < 0.1, axis
    assert metrics['solver_failures'] == 0


def test_case1_flmpc_tracks_pitch_step_and_roll_sine():
    """Case 1: the pitch step settles within the paper's ~1 s, yaw stays near 0, bounds hold."""
    metrics = metrics_for(1, 'flmpc')
    assert metrics['settling_time_s']['pitch'] <= 1.0
    assert metrics['peak_error_last_half_rad']['yaw'] < 0.01
    assert metrics['rms_error_rad']['roll'] < 0.1  # 0.5 rad sine, tracked with a lag
    assert metrics['constraint_violations'] == 0
