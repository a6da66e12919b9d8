"""
The performance budgets flmpc-bench reports against: met or MISSED, never asserted in tests.

A wall-clock figure (a latency, a cadence, a rate, a memory growth) depends on the
machine and its load, so the tests keep only the functional deadlines (the watchdog
trips, the stream stops and resumes) and these budgets moved here. Each one names the
figure of a bench report it reads, its bounds, and where it came from. ``verdicts``
turns a report into {budget name: met}; a figure that was not measured (None, a process
that exited) is MISSED.
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional

MB = 2 ** 20


@dataclass(frozen=True)
class Budget:
    """One recorded budget: ``low <= figure(report) <= high`` (None: that side is open)."""

    name: str
    figure: Callable[[dict], Optional[float]]
    low: Optional[float] = None
    high: Optional[float] = None
    origin: str = ''

    def met(self, report: dict) -> bool:
        """Say whether the report's figure is within the bounds."""
        try:
            value = self.figure(report)
        except (KeyError, TypeError, ZeroDivisionError):
            return False
        if value is None or not math.isfinite(value):
            return False
        return ((self.low is None or value >= self.low)
                and (self.high is None or value <= self.high))


def _max_growth(report: dict) -> Optional[float]:
    growth = report['rss_growth_bytes'].values()
    return None if any(g is None for g in growth) else max(growth, default=0.0)


def _rate_error(rate_key: str, nominal_key: str) -> Callable[[dict], float]:
    """Relative error of a measured rate against its nominal rate."""
    return lambda report: abs(report[rate_key] / report[nominal_key] - 1.0)


# flmpc-bench soak: the full loop (sim_node, controller, bridge, peer) for minutes
SOAK_BUDGETS = (
    Budget('all processes alive', lambda r: float(all(r['alive'].values())), low=1.0),
    # from the end of the soak's warm-up: start-up allocation is not a leak
    Budget('rss growth after warm-up <= 1 MB per process', _max_growth, high=1 * MB,
           origin='docs/reliability.md#soak'),
    Budget('zero cycles later than 2 Ts', lambda r: r['cycles_later_than_2_ts'], high=0),
    Budget('zero non-finite outputs', lambda r: r['non_finite_outputs'], high=0),
    Budget('latency max < 200 ms', lambda r: r['latency_ms']['max'], high=200.0,
           origin='test_controller_node.py test_timer_steps_on_one_state_take_its_latency_once'
           ' (latency_ms_max)'),
    Budget('torque cadence within 10 % of 1 / Ts', _rate_error('torque_rate_hz', 'loop_rate_hz'),
           high=0.10, origin='test_faults.py state flood test (commands per Ts under the flood)'),
    Budget('SET_ATTITUDE_TARGET rate within 10 % of rate_hz',
           _rate_error('set_attitude_target_rate_hz', 'bridge_rate_hz'), high=0.10,
           origin='test_mavlink_bridge.py test_udp_px4_fields_rate_heartbeat_requests_and_echo'),
)


def _pieces_below_step(pieces) -> Callable[[dict], Optional[float]]:
    """Sum of the timed pieces' medians over the step's median (below 1: they nest)."""
    def figure(parts: dict) -> Optional[float]:
        return sum(parts[piece] for piece in pieces) / parts['step']
    return figure


def parts_budgets(pieces) -> tuple:
    """Budgets of one controller's ``flmpc-bench parts`` figures."""
    return (
        Budget('timed pieces sum below the whole step', _pieces_below_step(pieces), high=1.0,
               origin='test_bench_parts.py test_timed_pieces_leave_the_step_unchanged'),
    )


def verdicts(budgets, report: dict) -> dict:
    """Return {budget name: met} for a report."""
    return {budget.name: budget.met(report) for budget in budgets}


def format_verdicts(results: dict, prefix: str = '  ') -> list:
    """Return one 'budget NAME: met|MISSED' line per budget."""
    return [f'{prefix}budget {name}: {"met" if met else "MISSED"}'
            for name, met in results.items()]
