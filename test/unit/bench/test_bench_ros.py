"""flmpc_ros.bench.ros's summaries: where a cycle's CPU goes, the latency target, the best rate."""

from flmpc_ros.bench.ros import (cycle_breakdown, CYCLE_COLUMNS, format_cycles,
                                 format_table, highest_sustained_rates)
import pytest


def test_the_rest_is_the_cpu_per_cycle_less_the_timed_pieces():
    report = {'cycle_us.convert': '50.0', 'cycle_us.compensation': '100.0',
              'cycle_us.step': '150.0', 'cycle_us.publish_torque': '200.0',
              'cycle_us.publish_targets': '100.0', 'cycle_us.diagnostics': '2000.0',
              'cycle_us_p99.step': '900.0', 'diagnostics_period_s': '1.0', 'steps': '10'}
    # 40 % of a core at 250 Hz: 1600 us of CPU per cycle
    cycle = cycle_breakdown(report, cpu=0.4, rate=250.0)
    assert cycle['cpu'] == pytest.approx(1600.0)
    # one 2 ms report per second is 8 us of each of the 250 cycles
    assert cycle['diagnostics'] == pytest.approx(8.0)
    assert cycle['rest'] == pytest.approx(1600.0 - (50 + 100 + 150 + 200 + 100 + 8))
    assert set(cycle) == set(CYCLE_COLUMNS)  # p99 values and other keys are not pieces


def test_the_pass_through_has_its_cpu_per_cycle_only():
    assert cycle_breakdown({}, cpu=0.1, rate=500.0) == {'cpu': pytest.approx(200.0)}
    table = format_cycles({'passthrough@500': {'cycle_us': {'cpu': 200.0}}})
    row = table.splitlines()[-1].split()
    assert row[0] == 'passthrough@500' and row[-1] == '200.0' and row.count('-') == 7


def _run(states, missed, late):
    return {'states': states, 'missed': missed, 'late': late}


def test_the_highest_sustained_rate_allows_no_miss_and_one_percent_late():
    results = {
        'controller@100': _run(1000, 0, 0), 'controller@250': _run(2500, 0, 25),  # 1 %: ok
        'controller@500': _run(5000, 4, 10), 'controller@1000': _run(10000, 0, 101),
        'passthrough@100': _run(1000, 0, 0), 'passthrough@250': _run(2500, 0, 26),
        'passthrough@500': _run(5000, 0, 12), 'passthrough@1000': _run(0, 0, 0),
        'controller@100 fifo50': _run(1000, 1, 0),
    }
    best = highest_sustained_rates(results, [100.0, 250.0, 500.0, 1000.0], [0, 50])
    assert best[('controller', 0)] == 250.0
    # 26 late of 2500 is over 1 %, 12 of 5000 is not; a run with no states proves nothing
    assert best[('passthrough', 0)] == 500.0
    assert best[('controller', 50)] is None and best[('passthrough', 50)] is None


def _timed(p99_ms, step_p99_ms, cpu_us):
    return {'latency_ms': {'p50': 0.3, 'p99': p99_ms, 'max': 2.0},
            'end_to_end_ms': {'p50': 0.4, 'p99': 1.0, 'max': 3.0}, 'missed': 0, 'late': 0,
            'cpu_percent': 30.0, 'step_p99_ms': step_p99_ms, 'cycle_us': {'cpu': cpu_us},
            'states': 5000}


@pytest.mark.parametrize('controller_p99, verdict', [(0.99, 'met'), (1.01, 'MISSED')])
def test_the_latency_target_is_the_floor_plus_the_step_plus_0_2_ms(controller_p99, verdict):
    # the bound: controller p99 <= pass-through p99 + solver p99 + 0.2 ms
    results = {'controller@500': _timed(controller_p99, 0.3, 700.0),
               'passthrough@500': _timed(0.5, None, 350.0)}
    line = next(line for line in format_table(results, [500.0]).splitlines()
                if line.startswith('500:'))
    assert f'{controller_p99:.3f} vs 1.000 -> {verdict}' in line
    assert 'CPU per cycle 2.00x' in line
