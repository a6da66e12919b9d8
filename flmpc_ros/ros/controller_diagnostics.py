"""
What the controller node counts and reports: step statistics and its ``/diagnostics``.

``StepStats`` holds the counters and the rolling windows (step times, latencies, the
pieces of a cycle) and has no ROS in it. ``ControllerDiagnostics`` owns one, records
each step (and warns once when the controller enters its recovery mode), counts
refused inputs, and builds and publishes the report: level, message and keys
(docs/nodes.md lists them), including what the controller reports of itself
(``estimator_report()``, and ``timing_report()`` where it has one).
"""

from collections import Counter, deque
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from flmpc_ros.ros.controller_inputs import rejection_kind
import numpy as np

# the pieces of one control cycle the diagnostics time (cycle_us.<piece>; the bench adds
# the process's CPU per cycle, and the rest is the executor's and the middleware's)
CYCLE_PIECES = ('convert', 'compensation', 'step', 'publish_torque', 'publish_targets')
PROBLEMS = ('solver fallback', 'controller error', 'non-finite output', 'rejected input')


def _summary(window) -> dict:
    if not window:
        return {key: float('nan') for key in ('mean', 'p50', 'p99', 'max')}
    values = np.fromiter(window, dtype=float)
    p50, p99 = np.percentile(values, [50.0, 99.0])
    return {'mean': values.mean(), 'p50': p50, 'p99': p99, 'max': values.max()}


def diagnostic_text(value) -> str:
    """Write a number (6 significant digits), a vector or anything else as text."""
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, (list, tuple, np.ndarray)):
        return '[' + ', '.join(diagnostic_text(float(v)) for v in value) + ']'
    return str(value)


class StepStats:
    """Counters and rolling step times and latencies for the diagnostics (no ROS in here)."""

    def __init__(self, window: int):
        self.step_ms = deque(maxlen=window)
        self.latency_ms = deque(maxlen=window)
        self.steps = 0
        self.fallbacks = 0
        self.safe_outputs = 0
        self.controller_errors = 0
        self.non_finite_outputs = 0
        self.rejected = Counter()
        self.last_status = 'no step yet'
        self.last_compensation_s = 0.0
        self.compensation_skipped = 0
        self.publish_stalls = 0          # publish calls that blocked the loop longer than Ts
        self.publish_stall_max_s = 0.0
        self.states_reused = 0           # timer mode: steps on a state answered before
        self.steps_not_engaged = 0       # steps afresh, zero torque: autopilot not engaged
        self.targets_published = Counter()  # 'attitude', 'rate': targets sent (subscribed)
        self.mode = 'no step yet'        # the controller's mode: its law's name, or recovery
        self.recovery_entries = 0
        self.recovery_time_s = 0.0
        self.cycle_ns = {piece: deque(maxlen=window) for piece in CYCLE_PIECES}
        self.diagnostics_ns = deque(maxlen=64)  # building and publishing one report

    def record_step(self, info):
        """Count one controller step, its step time and the controller's mode."""
        self.steps += 1
        self.fallbacks += int(info.fallback_used)
        self.step_ms.append(1e3 * info.step_time_s)
        self.last_status = info.status
        # read with defaults: a controller's StepInfo may predate the recovery mode
        self.mode = getattr(info, 'mode', self.mode)
        self.recovery_entries = getattr(info, 'recovery_entries', self.recovery_entries)
        self.recovery_time_s = getattr(info, 'recovery_time_s', self.recovery_time_s)

    def record_latency(self, seconds: float):
        """Record one receipt-to-publish latency."""
        self.latency_ms.append(1e3 * seconds)

    def restart_windows(self, window: int):
        """Empty the rolling statistics and give them a new length; counters stay."""
        self.step_ms = deque(maxlen=window)
        self.latency_ms = deque(maxlen=window)
        self.cycle_ns = {piece: deque(maxlen=window) for piece in CYCLE_PIECES}
        self.diagnostics_ns.clear()

    def record_piece(self, piece: str, started_ns: int) -> int:
        """Record the time of one piece of a cycle, begun at ``started_ns``; return now."""
        now = time.perf_counter_ns()
        self.cycle_ns[piece].append(now - started_ns)
        return now

    def record_publish(self, took_s: float):
        """Count one publish that blocked the loop for ``took_s``."""
        self.publish_stalls += 1
        self.publish_stall_max_s = max(self.publish_stall_max_s, took_s)

    def cycle_summary(self) -> dict:
        """Mean and p99 (us) of each piece of a cycle over the window, and of a report."""
        values = {}
        for piece, window in (*self.cycle_ns.items(), ('diagnostics', self.diagnostics_ns)):
            if window:
                times = np.asarray(window, dtype=float) * 1e-3
                values[f'cycle_us.{piece}'] = f'{times.mean():.2f}'
                values[f'cycle_us_p99.{piece}'] = f'{np.percentile(times, 99):.2f}'
        return values

    def record_safe(self, reason: str):
        """Count one safe (zero-torque) output."""
        self.safe_outputs += 1
        self.last_status = f'safe output: {reason}'

    def step_summary(self) -> dict:
        """Mean, median, p99 and max step time in ms over the window (nan before any step)."""
        return _summary(self.step_ms)

    def latency_summary(self) -> dict:
        """Mean, median, p99 and max receipt-to-publish latency in ms over the window."""
        return _summary(self.latency_ms)

    def problems(self) -> tuple:
        """Return the counters whose growth makes a report WARN."""
        return (self.fallbacks, self.controller_errors, self.non_finite_outputs,
                sum(self.rejected.values()))


class ControllerDiagnostics:
    """
    The controller node's statistics and report.

    ``node`` is the controller node: its logger, clock, fully qualified name, settings
    and the state of its loop (``diagnostic_state()``) go into the report.
    """

    def __init__(self, node, window: int):
        self.node = node
        self.stats = StepStats(window)
        self._problems_reported = self.stats.problems()
        self.failures_before = 0  # solver failures of controllers replaced at run time

    def record_step(self, info) -> None:
        """Count a step; warn once on each entry into the controller's recovery mode."""
        self.stats.record_step(info)
        if getattr(info, 'entered_recovery', False):
            self.node.get_logger().warning(
                f'controller entered recovery (entry {self.stats.recovery_entries}): '
                f'{info.status}')

    def reject(self, source: str, error, numbers=None, kind=None) -> None:
        """Count (per reason) and log a refused input."""
        reason = f'{source}_{kind or rejection_kind(numbers)}'
        self.stats.rejected[reason] += 1
        self.node.get_logger().warning(f'rejected {source}: {error}',
                                       throttle_duration_sec=1.0)

    def retire(self, controller) -> None:
        """Keep the failures of a controller that is being replaced or dropped."""
        if controller is not None:
            self.failures_before += controller.failures

    def level_and_message(self, stale: bool, state_detail: str):
        """ERROR while the state is stale, WARN when a problem counter grew, else OK."""
        problems = self.stats.problems()
        grew = [now > before for now, before in zip(problems, self._problems_reported)]
        self._problems_reported = problems
        if stale:
            return DiagnosticStatus.ERROR, f'state stale ({state_detail})'
        if any(grew):
            return DiagnosticStatus.WARN, ', '.join(n for n, g in zip(PROBLEMS, grew) if g)
        return DiagnosticStatus.OK, 'running'

    def values(self, controller, loop: dict) -> dict:
        """Every key of the report, as text; ``loop``: the node's own keys."""
        stats = self.stats
        values = {
            'controller_type': loop.pop('controller_type'),
            'steps': stats.steps,
            **{f'step_ms_{key}': f'{value:.4f}' for key, value in stats.step_summary().items()},
            **{f'latency_ms_{key}': f'{value:.4f}'
               for key, value in stats.latency_summary().items()},
            'statistics_samples': len(stats.latency_ms),
            'states_reused': stats.states_reused,
            'targets_published.attitude': stats.targets_published['attitude'],
            'targets_published.rate': stats.targets_published['rate'],
            'last_status': stats.last_status,
            'mode': stats.mode,
            'recovery_entries': stats.recovery_entries,
            'time_in_recovery_s': f'{stats.recovery_time_s:.4f}',
            'solver_failures': self.failures_before + controller.failures,
            'rejected_inputs': sum(stats.rejected.values()),
            **{f'rejected_inputs.{reason}': count for reason, count in stats.rejected.items()},
            **stats.cycle_summary(),
            'delay_compensation_s': f'{stats.last_compensation_s:.4f}',
            'delay_compensation_skipped': stats.compensation_skipped,
            'safe_output_count': stats.safe_outputs,
            'controller_errors': stats.controller_errors,
            'non_finite_outputs': stats.non_finite_outputs,
            'publish_stalls': stats.publish_stalls,
            'steps_not_engaged': stats.steps_not_engaged,
            'publish_stall_max_s': f'{stats.publish_stall_max_s:.4f}',
            **loop,
        }
        # what a controller reports of itself: an online model estimate, and (flmpc_rate)
        # the autopilot plant's timing
        reports = [('estimator', controller.estimator_report)]
        if hasattr(controller, 'timing_report'):  # the autopilot plant's controllers only
            reports.insert(0, ('timing', controller.timing_report))
        for prefix, report in reports:
            values.update({f'{prefix}.{key}': diagnostic_text(value)
                           for key, value in report().items()})
        return {key: str(value) for key, value in values.items()}

    def publish(self, publish, controller, stale: bool, state_detail: str, loop: dict):
        """Build the report and send it with ``publish``, timing both."""
        started = time.perf_counter_ns()
        node = self.node
        status = DiagnosticStatus()
        status.name = f'{node.get_fully_qualified_name()}: attitude controller'
        status.hardware_id = 'flmpc_ros'
        status.level, status.message = self.level_and_message(stale, state_detail)
        status.values = [KeyValue(key=k, value=v)
                         for k, v in self.values(controller, loop).items()]
        report = DiagnosticArray()
        report.header.stamp = node.get_clock().now().to_msg()
        report.status = [status]
        publish(report)
        self.stats.diagnostics_ns.append(time.perf_counter_ns() - started)
