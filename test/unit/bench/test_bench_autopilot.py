"""
flmpc-bench autopilot's identification table (flmpc_ros.bench.autopilot.identify_cell).

Reference: the vehicle's own 63 % time per axis from an open-loop 0.5 rad/s rate step of a
fresh px4_like loop (px4_like_time_to_63, which test_autopilot_vehicle holds to PX4's figures),
not anything the controller computes.
"""

from flmpc_ros.bench.autopilot import (
    autopilot_settings, Cell, format_identification, identify_cell)
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.rate_loop import margin_for_peak_gain
from flmpc_ros.sim.autopilot import px4_like_time_to_63
import numpy as np
import pytest


def test_px4_default_loop_identified_within_15_percent_after_a_case2_step():
    """PX4's default loop, 50 ms links, 50 Hz: each axis within 15 %; the margin its own."""
    quad = load_quadrotor_params()
    cell = Cell('px4_like', 0.0, 0.05, 50.0, 'case2', 0.3, 0.03)
    row = identify_cell(cell, autopilot_settings(), quad)
    truth = px4_like_time_to_63(quad, load_controller_settings(), 0.03, 0.3)
    np.testing.assert_allclose(row['truth_s'], truth)
    assert truth[2] == pytest.approx(0.3, rel=0.01)
    assert all(row['confident'])
    np.testing.assert_allclose(row['identified_s'], truth, rtol=0.15)
    settings = autopilot_settings()
    # PX4's rate PID overshoots: a peak gain over 1, and the margin that follows from it
    assert min(row['peak_gains']) > 1.0
    np.testing.assert_allclose(row['rate_margin'], np.maximum(
        settings['rate_margin'], margin_for_peak_gain(row['peak_gains'], settings['rate_min'],
                                                      settings['rate_max'])))
    assert 'within 15 %' in format_identification(row)
