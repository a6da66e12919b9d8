"""
flmpc-bench's timing guard: every row timed alone and in the round robin, and compared.

No timing is asserted (speed is the bench's to measure); the tests check that both passes
time every step of every row, that the spread is the ratio of the two medians, that the flag
is exactly the rows outside the 2x band, and that the guard prints one line per row.
"""

from dataclasses import replace

from flmpc_ros.bench.replay import format_guard, replay_timing, SPREAD_LIMIT
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
import pytest

SETTINGS = load_controller_settings()
QUAD = load_quadrotor_params()


@pytest.fixture(scope='module')
def timing():
    scenario = replace(load_scenario(builtin_scenario_path('case2')), duration_s=0.3)
    return replay_timing(scenario, ['flmpc_exact', 'cascaded'], SETTINGS, QUAD)


def test_every_row_is_timed_alone_and_in_the_round_robin(timing):
    assert set(timing) == {'flmpc_exact', 'cascaded', 'qp_floor', 'unconstrained'}
    for name, stats in timing.items():
        assert stats['samples'] == stats['round_robin']['samples'] == 30, name
        assert stats['spread'] == pytest.approx(stats['round_robin']['median'] / stats['median'])
        outside = not (1.0 / SPREAD_LIMIT <= stats['spread'] <= SPREAD_LIMIT)
        assert stats['flagged'] == outside


def test_the_guard_prints_every_row_and_names_the_flagged_ones(timing):
    # the input is set here, not left to the measured spreads (under load a real row can
    # come out flagged too): cascaded alone flagged
    calm = {name: dict(stats, flagged=False) for name, stats in timing.items()}
    flagged = dict(calm, cascaded=dict(timing['cascaded'], spread=SPREAD_LIMIT * 1.5,
                                       flagged=True))
    lines = format_guard(flagged)
    for name in timing:
        assert sum(line.split()[0] == name for line in lines[1:-1]) == 1
    assert [line for line in lines if line.split()[0] == 'cascaded'][0].endswith('FLAGGED')
    assert lines[-1].endswith('flagged: cascaded')
    assert format_guard(calm)[-1].endswith('0 row(s) flagged')
