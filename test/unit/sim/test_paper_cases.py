"""
The paper's three cases on the nonlinear plant: the acceptance bounds of the core.

Each bound is taken from the paper (Table 2 and Section 4.2) or from the physical
bounds, never from this package's own output.
"""

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from flmpc_ros.sim.simulation import run_closed_loop
import pytest

PAPER_SETTLING_S = {'roll': 0.83, 'pitch': 0.95, 'yaw': 2.07}  # Table 2, FLMPC
AXES = ('roll', 'pitch', 'yaw')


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


def test_case2_lmpc_pitch_shows_coupling(case2_flmpc):
    """LMPC, linearized at hover, settles its pitch later than FLMPC (paper: 2.7 vs 0.95 s)."""
    lmpc = metrics_for(2, 'lmpc')
    assert lmpc['settling_time_s']['pitch'] > case2_flmpc['settling_time_s']['pitch']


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
