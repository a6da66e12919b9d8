"""
flmpc-bench ros: the controller node's latency and cadence over real DDS.

For each rate (100, 250, 500 and 1000 Hz) and each pipeline, separate processes run on a
private ROS domain, LOCALHOST only:

    sim_node (RK4 at 1 kHz, state published at the rate) -> node under test -> torque
    reference (case-2 setpoints)                          ->

where the node under test is the ``controller`` (loop_mode per_state, ts = 1/rate) or
a pass-through node that answers every state with a zero torque at once: the DDS
floor. This process subscribes to the state and to the torque and matches them by
header stamp (the controller stamps each command with its state's stamp):

- latency (the issue's figure): from the middleware's receipt of the state in the node
  under test to the return of its torque publish, on the node's system clock. The
  controller reports it in /diagnostics over its ``statistics_window``, which this
  probe restarts when the window opens (so it covers the window and up to one report
  period after it); the pass-through node sends its own figure back in the reply's
  unused ``force.x`` (bench only);
- end to end: from sim_node's publish of a state to the node's publish of its torque,
  both DDS source timestamps, so one DDS hop plus the node's work, free of this
  probe's own scheduling;
- missed cycles: states that never got a torque; late cycles: end to end > 1 period;
- CPU: user + system time of the node's process over the window, in % of one core;
- step p99: the controller's own ``step_ms_p99`` from /diagnostics;
- the highest rate of the sweep (``--rates``) with 0 missed and at most 1 % late cycles,
  per pipeline and scheduler;
- where a cycle goes (controller): the node times each piece of a cycle around its call
  (``cycle_us.*`` in /diagnostics: convert, compensation, step, each publish, and a
  diagnostics report, spread over the cycles of its period); the process's CPU per cycle
  less those pieces is the rest: the executor's wait set and dispatch, the take and
  deserialization of the message, and the middleware's own threads. The pass-through's
  CPU per cycle is the floor of the same process skeleton's cost.

``--profile`` records a sampling profile (py-spy, a bench extra) of the node under test
over each window, as a flame graph ``<out>/profile-<run>.svg``.
"""

import argparse
import json
from pathlib import Path
import shutil
import subprocess
import sys
import time

from flmpc_ros.bench import churn, fifo_loops
from flmpc_ros.bench.stats import percentiles
from flmpc_ros.ros import processes, realtime, topics, wiring
from flmpc_ros.ros.messages import stamp_ns
import numpy as np

PIPELINES = ('controller', 'passthrough')
SWEEP_RATES_HZ = (100.0, 250.0, 500.0, 1000.0)
WARMUP_S = 3.0
ANSWER_TIMEOUT_S = 30.0
PROBE_QUEUE_DEPTH = 1000


def build_parser():
    """Build the command-line parser of ``flmpc-bench ros``."""
    parser = argparse.ArgumentParser(prog='flmpc-bench ros', description=__doc__.split('\n')[1])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='measured seconds per rate and pipeline (default 30)')
    parser.add_argument('--rates', type=float, nargs='+', default=None,
                        help='state rates to sweep, Hz (default 100 250 500 1000; with '
                             '--peer-churn 100 500)')
    parser.add_argument('--domain-id', type=int, default=88)
    parser.add_argument('--fifo-priority', type=int, nargs='+', default=[0, 50],
                        metavar='P',
                        help='run each pipeline with the loop thread of its node under test '
                             "at each SCHED_FIFO priority P (the controller's fifo_priority "
                             'parameter; the middleware threads stay normal); 0: the normal '
                             'scheduler (default: 0 50); with --fifo-loops: the priority')
    parser.add_argument('--fifo-loops', type=int, default=0, metavar='N',
                        help='instead: N closed loops at once, each controller asking for '
                             'SCHED_FIFO; their rates and SIGINT exit times')
    parser.add_argument('--quick', action='store_true', help='3 s per run (proves it works)')
    parser.add_argument('--profile', action='store_true',
                        help='record a py-spy flame graph of the node under test per run')
    parser.add_argument('--out', default='out/bench')
    parser.add_argument('--peer-churn', action='store_true',
                        help='instead: subscribers to every output started and killed '
                             '(SIGKILL, SIGINT) every few seconds; the worst publish block '
                             'and torque gap (--duration: seconds of churn per rate)')
    parser.add_argument('--churn-period', type=float, default=churn.CHURN_PERIOD_S,
                        help='--peer-churn: seconds each subscriber lives (default '
                             f'{churn.CHURN_PERIOD_S:g})')
    parser.add_argument('--fastdds-profile', default='', metavar='XML',
                        help='--peer-churn: the Fast DDS profile of the loop; none: Fast DDS '
                             "as rmw_fastrtps sets it up (default: the package's "
                             'config/fastdds_loopback_udp.xml)')
    parser.add_argument('--passthrough-node', metavar='LATENCY_FILE', help=argparse.SUPPRESS)
    parser.add_argument('--passthrough-fifo', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--churn-subscriber', action='store_true', help=argparse.SUPPRESS)
    return parser


def main(argv=None) -> int:
    """Run every (rate, pipeline), print the table, write bench_ros.json."""
    args = build_parser().parse_args(argv)
    if args.passthrough_node:
        return run_passthrough(args.passthrough_node, args.passthrough_fifo)
    if args.churn_subscriber:
        return churn.run_churn_subscriber()
    if args.peer_churn:
        args.rates = args.rates or list(churn.CHURN_RATES_HZ)
        return churn.main_churn(args)
    args.rates = args.rates or list(SWEEP_RATES_HZ)
    duration = 3.0 if args.quick else args.duration
    if args.fifo_loops:
        return fifo_loops.main_fifo_loops(args)
    priorities = [p for p in args.fifo_priority if p == 0 or realtime.fifo_permitted(p)]
    skipped = sorted(set(args.fifo_priority) - set(priorities))
    if skipped:
        print(f'[bench ros] SCHED_FIFO not permitted here: '
              f'priorities {skipped} skipped',
              file=sys.stderr, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    profiler = shutil.which('py-spy') if args.profile else None
    if args.profile and profiler is None:
        print('[bench ros] --profile: py-spy is not installed (pip install py-spy, or '
              'scripts/bench.sh); no profiles', file=sys.stderr, flush=True)
    results = {}
    for priority in priorities:
        for rate in args.rates:
            for pipeline in PIPELINES:
                name = _run_name(pipeline, rate, priority)
                print(f'[bench ros] {name} for {duration:g} s', file=sys.stderr, flush=True)
                profile = out / f"profile-{name.replace('@', '-').replace(' ', '-')}.svg" \
                    if profiler else None
                results[name] = measure(pipeline, rate, duration, args.domain_id, priority,
                                        profile)
    report = {'duration_s': duration, 'results': results, 'highest_sustained_hz': {
        f'{pipeline} fifo{priority}' if priority else pipeline: rate
        for (pipeline, priority), rate in highest_sustained_rates(
            results, args.rates, priorities).items()}}
    (out / 'bench_ros.json').write_text(json.dumps(report, indent=2))
    print(format_table(results, args.rates, priorities))
    print(format_cycles(results))
    return 0


def _run_name(pipeline, rate, priority):
    return f'{pipeline}@{rate:g}' + (f' fifo{priority}' if priority else '')


def node_commands(pipeline, rate, latency_file, priority=0):
    """Return the command lines of the pipeline's processes (the launch file's nodes)."""
    specs = wiring.updated(wiring.closed_loop('case2', controller_fifo_priority=priority), {
        'sim_node': {'rate_hz': 1000.0, 'state_rate_hz': float(rate)},
        # the same load in both pipelines: the reference publishes whoever listens
        'reference': {'wait_subscribers': 0},
        'controller': {'loop_mode': 'per_state', 'ts': 1.0 / rate, 'state_timeout_s': 0.5}})
    commands = wiring.command_lines(specs, processes.installed_executable('sim_node').parent,
                                    Path(latency_file).parent / 'params')
    if pipeline == 'passthrough':
        commands['passthrough'] = [sys.executable, '-m', 'flmpc_ros.bench.ros',
                                   '--passthrough-node', str(latency_file),
                                   '--passthrough-fifo', str(priority)]
        del commands['controller']
    return commands


def measure(pipeline, rate, duration, domain_id, priority=0, profile=None):
    """Run one pipeline and return its figures; ``profile``: py-spy's flame graph there."""
    import os
    import tempfile
    os.environ.update(processes.ros_environment(domain_id))  # this process too: LOCALHOST
    import rclpy
    window_steps = int(rate * (duration + 5.0))
    latency_file = Path(tempfile.mkdtemp(prefix='flmpc-bench-ros-')) / 'passthrough.json'
    procs = {name: processes.start_process(command, domain_id)
             for name, command in node_commands(pipeline, rate, latency_file,
                                                priority).items()}
    context = rclpy.Context()
    # the probe stays on the normal scheduler: a FIFO thread of its own would count as a
    # FIFO loop, and the node under test would be refused its one
    try:
        rclpy.init(context=context, domain_id=domain_id)
        probe = _Probe(context)
        # discovery can take seconds on a loaded machine: warm up once answers flow
        if not probe.spin_until_answering(ANSWER_TIMEOUT_S):
            raise RuntimeError(f'{pipeline} answered no state in {ANSWER_TIMEOUT_S:g} s')
        probe.spin_for(WARMUP_S)
        if pipeline == 'controller':
            probe.restart_controller_statistics(window_steps)
        cpu_start, wall_start = processes.cpu_seconds(procs[pipeline].pid), time.monotonic()
        sampler = _start_profile(procs[pipeline].pid, duration, profile) if profile else None
        probe.start_window()
        probe.spin_for(duration)
        probe.stop_window()
        _finish_profile(sampler)
        probe.spin_for(min(0.5, 20.0 / rate))  # let the answers to the last states arrive
        if pipeline == 'controller':
            probe.wait_for_report(timeout=3.0)
        cpu = (processes.cpu_seconds(procs[pipeline].pid) - cpu_start) / \
            (time.monotonic() - wall_start)
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
        processes.stop_processes(procs.values())
    if pipeline == 'passthrough':
        probe.in_node_ms = _passthrough_latencies(latency_file, probe.states)
    return probe.figures(rate, cpu)


def _start_profile(pid: int, duration: float, path: Path):
    """Start py-spy sampling ``pid`` for ``duration`` s into a flame graph at ``path``."""
    # --nonblocking: the node is not paused to be sampled, so it runs as measured
    return subprocess.Popen(
        [shutil.which('py-spy'), 'record', '--pid', str(pid), '--duration',
         str(max(1, round(duration))), '--rate', '250', '--nonblocking', '--format',
         'flamegraph', '--output', str(path)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _finish_profile(sampler) -> None:
    if sampler is None:
        return
    try:
        _, errors = sampler.communicate(timeout=30.0)
    except subprocess.TimeoutExpired:
        sampler.kill()
        errors = 'timed out'
    if sampler.returncode:
        print(f'[bench ros] py-spy failed: {errors.strip()[-300:]}', file=sys.stderr, flush=True)


def _passthrough_latencies(latency_file, window_states) -> list:
    """Return the pass-through's receipt-to-publish times (ms) of the window's states."""
    if not latency_file.exists():
        return []
    recorded = json.loads(latency_file.read_text())
    return [recorded[str(key)] for key in window_states if str(key) in recorded]


def _deep(profile):
    import copy
    profile = copy.copy(profile)
    profile.depth = PROBE_QUEUE_DEPTH
    return profile


class _Probe:
    """The measuring node: state and torque receive times, keyed by header stamp."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.node import Node
        from flmpc_ros.ros.executor import ControlExecutor
        from sensor_msgs.msg import Imu
        self.node = Node('bench_probe', context=context)
        self.executor = ControlExecutor(context=context)
        self.executor.add_node(self.node)
        self.states, self.torques, self.window = {}, {}, None
        self.seen, self.answering = set(), False
        self.in_node_ms, self.report = [], {}
        # the instrument must not drop what it measures: its own queues are deep
        self.node.create_subscription(Imu, topics.STATE_IMU, self._on_state,
                                      _deep(topics.qos(topics.STATE_IMU)))
        self.node.create_subscription(WrenchStamped, topics.TORQUE_COMMAND, self._on_torque,
                                      _deep(topics.qos(topics.TORQUE_COMMAND)))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                      topics.qos(topics.DIAGNOSTICS))

    @staticmethod
    def _key(msg):
        return stamp_ns(msg.header.stamp)

    def _on_state(self, msg, info):
        key = self._key(msg)
        self.seen.add(key)
        if self.window == 'open':
            self.states[key] = info['source_timestamp']

    def _on_torque(self, msg, info):
        # kept whatever the order: the answer can reach this node before the state does
        key = self._key(msg)
        self.torques.setdefault(key, info['source_timestamp'])
        self.answering = self.answering or key in self.seen

    def _on_diagnostics(self, msg):
        for status in msg.status:
            self.report = {value.key: value.value for value in status.values}

    def restart_controller_statistics(self, steps):
        """Set the controller's statistics_window: a change restarts its statistics."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient
        from flmpc_ros.ros.node_runner import call_until_answered
        client = AsyncParameterClient(self.node, 'controller')
        if not client.wait_for_services(timeout_sec=5.0):
            raise RuntimeError('the controller has no parameter services')
        response = call_until_answered(
            self.executor,
            lambda: client.set_parameters([Parameter('statistics_window', value=steps)]), 10.0)
        if response is None or not response.results[0].successful:
            raise RuntimeError('the controller did not take statistics_window')

    def wait_for_report(self, timeout):
        """Wait for the controller's next diagnostics report."""
        self.report = {}
        deadline = time.monotonic() + timeout
        while not self.report and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def spin_until_answering(self, timeout) -> bool:
        """Spin until a torque answers a state this probe saw; False on timeout."""
        deadline = time.monotonic() + timeout
        while not self.answering and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return self.answering

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def start_window(self):
        self.window = 'open'

    def stop_window(self):
        self.window = 'closed'

    def figures(self, rate, cpu):
        period_ms = 1e3 / rate
        end_to_end = np.array([self.torques[k] - t for k, t in self.states.items()
                               if k in self.torques]) * 1e-6
        missed = len(self.states) - end_to_end.size
        if self.in_node_ms:
            latency = percentiles(np.array(self.in_node_ms))
        else:
            latency = {key: self._reported(f'latency_ms_{key}') for key in ('p50', 'p99', 'max')}
        return {
            'states': len(self.states), 'answered': int(end_to_end.size), 'missed': int(missed),
            'late': int(np.count_nonzero(end_to_end > period_ms)),
            'latency_ms': latency, 'end_to_end_ms': percentiles(end_to_end),
            'cpu_percent': 100.0 * cpu, 'step_p99_ms': self._reported('step_ms_p99'),
            'cycle_us': cycle_breakdown(self.report, cpu, rate),
        }

    def _reported(self, key):
        value = self.report.get(key)
        return None if value is None else float(value)


def run_passthrough(latency_file, fifo_priority: int = 0) -> int:
    """
    Answer every state with a zero torque carrying its stamp, as fast as possible.

    It spins as the package's nodes do (``node_runner.spin_node``), so that it is the
    floor of the same process skeleton; ``fifo_priority`` > 0 raises its loop thread as
    the controller raises its own.

    At exit, write each state's receipt-to-publish time in ms, keyed by stamp, as JSON.
    """
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import Imu
    from flmpc_ros.ros.node_runner import (settle_garbage_collector, spin_node,
                                           use_fastdds_profile)
    use_fastdds_profile()  # the same transports as the package's nodes
    rclpy.init()
    node = rclpy.create_node('passthrough')
    publisher = node.create_publisher(WrenchStamped, topics.TORQUE_COMMAND,
                                      topics.qos(topics.TORQUE_COMMAND))

    latencies = {}

    def answer(msg, info):
        command = WrenchStamped()
        command.header = msg.header
        publisher.publish(command)
        received = info.get('received_timestamp') or time.time_ns()
        latencies[_Probe._key(msg)] = (time.time_ns() - received) * 1e-6
    node.create_subscription(Imu, topics.STATE_IMU, answer, topics.qos(topics.STATE_IMU))
    settle_garbage_collector()  # as every node of the package does
    refusal = realtime.request_fifo(fifo_priority) if fifo_priority else None
    if refusal:
        node.get_logger().error(f'SCHED_FIFO refused: {refusal}')
    try:
        spin_node(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        Path(latency_file).write_text(json.dumps(latencies))
    return 0


def cycle_breakdown(report: dict, cpu: float, rate: float) -> dict:
    """
    Return where one cycle's CPU goes, in us: the node's timed pieces and the rest.

    ``report``: the node's last /diagnostics values ({} for the pass-through, which has
    only its CPU per cycle); ``cpu``: the process's CPU over the window, in cores.
    """
    per_cycle = {'cpu': 1e6 * cpu / rate}
    pieces = {key.split('.', 1)[1]: float(value) for key, value in report.items()
              if key.startswith('cycle_us.')}
    if not pieces:
        return per_cycle
    period = float(report.get('diagnostics_period_s', 1.0))
    if 'diagnostics' in pieces:  # one report per period, spread over that period's cycles
        pieces['diagnostics'] /= period * rate
    per_cycle.update(pieces)
    per_cycle['rest'] = per_cycle['cpu'] - sum(pieces.values())
    return per_cycle


CYCLE_COLUMNS = ('convert', 'compensation', 'step', 'publish_torque', 'publish_targets',
                 'diagnostics', 'rest', 'cpu')


def format_cycles(results) -> str:
    """Format where a cycle's CPU goes (us, means), controller and pass-through."""
    lines = ['where a cycle goes (us of CPU per cycle, means over the window; rest = the '
             "process's CPU per cycle less the timed pieces: executor, take, middleware)",
             f'{"run":<18} ' + ' '.join(f'{c.replace("publish_", "pub_"):>12}'
                                        for c in CYCLE_COLUMNS)]
    for name, figures in results.items():
        cycle = figures.get('cycle_us', {})
        lines.append(f'{name:<18} ' + ' '.join(
            f'{cycle[c]:>12.1f}' if c in cycle else f'{"-":>12}' for c in CYCLE_COLUMNS))
    return '\n'.join(lines)


def format_table(results, rates, priorities=(0,)) -> str:
    """Format latency, cadence and CPU per rate, controller beside the DDS floor."""
    lines = ['latency: state receipt -> torque published, in the node; end to end: state '
             'published -> torque published',
             f'{"run":<18} {"latency p50":>11} {"p99":>7} {"max":>7} {"e2e p50":>8} '
             f'{"p99":>7} {"max":>7} {"missed":>6} {"late":>5} {"cpu %":>6} {"step p99":>10}']
    for name, figures in results.items():
        lat, e2e = figures['latency_ms'], figures['end_to_end_ms']
        solver = figures['step_p99_ms']
        lines.append(
            f'{name:<18} {_fmt(lat["p50"], 11)} {_fmt(lat["p99"])} {_fmt(lat["max"])} '
            f'{_fmt(e2e["p50"], 8)} {_fmt(e2e["p99"])} {_fmt(e2e["max"])} '
            f'{figures["missed"]:>6} {figures["late"]:>5} {figures["cpu_percent"]:>6.1f} '
            f'{"-" if solver is None else f"{solver:.3f}":>10}')
    for priority in priorities:
        for rate in rates:
            ctrl = results[_run_name('controller', rate, priority)]
            floor = results[_run_name('passthrough', rate, priority)]
            if ctrl['latency_ms']['p99'] is None or floor['latency_ms']['p99'] is None:
                continue
            extra = ctrl['latency_ms']['p99'] - floor['latency_ms']['p99']
            cpu_ratio = ctrl['cycle_us']['cpu'] / floor['cycle_us']['cpu']
            lines.append(f'{_run_name("", rate, priority)[1:]}: controller p99 - floor p99 = '
                         f'{extra:.3f} ms; target p99 <= floor p99 + step p99 + '
                         f'{LATENCY_ALLOWANCE_MS} ms: {_verdict(ctrl, floor)}; CPU per cycle '
                         f'{cpu_ratio:.2f}x the floor\'s; missed cycles: {ctrl["missed"]}')
    for (pipeline, priority), rate in highest_sustained_rates(results, rates,
                                                              priorities).items():
        scheduler = f'SCHED_FIFO {priority}' if priority else 'normal scheduler'
        lines.append(f'highest rate with 0 missed and <= 1 % late, {pipeline}, {scheduler}: '
                     + ('none of ' + ', '.join(f'{r:g}' for r in rates) + ' Hz' if rate is None
                        else f'{rate:g} Hz'))
    return '\n'.join(lines)


LATE_LIMIT = 0.01  # a rate is sustained with 0 missed cycles and at most 1 % late


def highest_sustained_rates(results, rates, priorities) -> dict:
    """
    Return {(pipeline, priority): the highest rate with 0 missed and <= 1 % late cycles}.

    None where no rate of the sweep qualifies; a rate above a failing one counts too, as
    each rate is its own run.
    """
    best = {}
    for pipeline in PIPELINES:
        for priority in priorities:
            sustained = [rate for rate in rates
                         if _sustained(results.get(_run_name(pipeline, rate, priority)))]
            best[(pipeline, priority)] = max(sustained) if sustained else None
    return best


def _sustained(figures) -> bool:
    return bool(figures) and figures['states'] > 0 and figures['missed'] == 0 and \
        figures['late'] <= LATE_LIMIT * figures['states']


LATENCY_ALLOWANCE_MS = 0.2  # the node's own work beyond the DDS floor and the step


def _verdict(figures, floor):
    solver, p99 = figures['step_p99_ms'], figures['latency_ms']['p99']
    if solver is None or p99 is None or floor['latency_ms']['p99'] is None:
        return 'not measured'
    bound = floor['latency_ms']['p99'] + solver + LATENCY_ALLOWANCE_MS
    return f'{p99:.3f} vs {bound:.3f} -> ' + ('met' if p99 <= bound else 'MISSED')


def _fmt(value, width=7):
    return f'{"-":>{width}}' if value is None else f'{value:>{width}.3f}'


if __name__ == '__main__':
    sys.exit(main())
