"""flmpc-bench budgets: each recorded budget judges the figure it names, met or MISSED."""

from flmpc_ros.bench import budgets, soak
import pytest

MB = 2 ** 20


def soak_report(**changes):
    """Return a soak report whose figures all meet their budgets, with ``changes``."""
    report = {
        'alive': {'sim_node': True, 'controller': True, 'reference': True,
                  'mavlink_bridge': True},
        'rss_growth_bytes': {'sim_node': 0.5 * MB, 'controller': 1 * MB, 'reference': 0,
                             'mavlink_bridge': 0.3 * MB},
        'cycles_later_than_2_ts': 0, 'non_finite_outputs': 0,
        'latency_ms': {'p50': 1.0, 'p99': 5.0, 'max': 150.0},
        'torque_rate_hz': 99.0, 'loop_rate_hz': 100.0,
        'set_attitude_target_rate_hz': 50.5, 'bridge_rate_hz': 50.0,
    }
    report.update(changes)
    return report


def test_a_report_within_every_budget_meets_them_all():
    results = budgets.verdicts(budgets.SOAK_BUDGETS, soak_report())
    assert len(results) == len(budgets.SOAK_BUDGETS) and all(results.values()), results


@pytest.mark.parametrize('changes, missed', [
    ({'latency_ms': {'p50': 1.0, 'p99': 5.0, 'max': 200.5}}, 'latency max < 200 ms'),
    ({'torque_rate_hz': 89.0}, 'torque cadence within 10 % of 1 / Ts'),
    ({'torque_rate_hz': 111.0}, 'torque cadence within 10 % of 1 / Ts'),
    ({'set_attitude_target_rate_hz': 44.0}, 'SET_ATTITUDE_TARGET rate within 10 % of rate_hz'),
    ({'rss_growth_bytes': {'sim_node': 1.5 * MB, 'controller': 0, 'reference': 0,
                           'mavlink_bridge': 0}}, 'rss growth after warm-up <= 1 MB per process'),
    ({'rss_growth_bytes': {'sim_node': 0, 'controller': 1.01 * MB, 'reference': 0,
                           'mavlink_bridge': 0}}, 'rss growth after warm-up <= 1 MB per process'),
    ({'cycles_later_than_2_ts': 1}, 'zero cycles later than 2 Ts'),
    ({'non_finite_outputs': 3}, 'zero non-finite outputs'),
    ({'alive': {'sim_node': False, 'controller': True}}, 'all processes alive'),
])
def test_a_figure_beyond_its_budget_is_missed_and_only_that_one(changes, missed):
    results = budgets.verdicts(budgets.SOAK_BUDGETS, soak_report(**changes))
    assert not results[missed]
    assert all(met for name, met in results.items()
               if name != missed and 'rss' not in name), results


def test_an_unmeasured_figure_is_missed():
    gone = soak_report(rss_growth_bytes={'sim_node': None, 'controller': 0, 'reference': 0,
                                         'mavlink_bridge': 0})
    results = budgets.verdicts(budgets.SOAK_BUDGETS, gone)
    assert not results['rss growth after warm-up <= 1 MB per process']


def test_parts_budget_reads_the_pieces_against_the_step():
    pieces = ('a', 'b')
    [budget] = budgets.parts_budgets(pieces)
    assert budget.met({'a': 3.0, 'b': 4.0, 'step': 10.0})
    assert not budget.met({'a': 6.0, 'b': 5.0, 'step': 10.0})


def test_soak_report_lists_every_budget_verdict():
    report = soak_report()
    report['targets'] = budgets.verdicts(budgets.SOAK_BUDGETS, report)
    lines = budgets.format_verdicts(report['targets'])
    assert len(lines) == len(budgets.SOAK_BUDGETS)
    assert all(line.endswith(': met') for line in lines)
    assert soak.BRIDGE_RATE_HZ == 50.0 and soak.TS == 0.01
