"""
flmpc-bench ros: the controller node's latency and cadence over real DDS.

For each rate (100 and 250 Hz) and each pipeline, separate processes run on a
private ROS domain, LOCALHOST only:

    sim_node (RK4 at 1 kHz, state published at the rate) -> node under test -> torque
    reference (case-2 setpoints)                          ->

where the node under test is the ``controller`` (loop_mode per_state, ts = 1/rate) or
a pass-through node that answers every state with a zero torque at once: the DDS
floor. This process subscribes to the state and to the torque and matches them by
header stamp (the controller stamps each command with its state's stamp):

- latency = receive time of the torque - receive time of its state, both here, so it
  holds the node's work plus one DDS hop (it can even be slightly negative when the
  answer reaches this process before the state does); controller minus pass-through
  is the cost of the control step in the node;
- missed cycles: states that never got a torque; late cycles: latency > 1 period;
- CPU: user + system time of the node's process over the window, in % of one core;
- solver p99: the controller's own ``solve_ms_p99`` from /diagnostics.
"""

import argparse
import json
from pathlib import Path
import sys
import time

import numpy as np

from . import processes, topics

PIPELINES = ('controller', 'passthrough')
WARMUP_S = 3.0


def build_parser():
    """Build the command-line parser of ``flmpc-bench ros``."""
    parser = argparse.ArgumentParser(prog='flmpc-bench ros', description=__doc__.split('\n')[1])
    parser.add_argument('--duration', type=float, default=30.0,
                        help='measured seconds per rate and pipeline (default 30)')
    parser.add_argument('--rates', type=float, nargs='+', default=[100.0, 250.0])
    parser.add_argument('--domain-id', type=int, default=88)
    parser.add_argument('--quick', action='store_true', help='3 s per run (proves it works)')
    parser.add_argument('--out', default='out/bench')
    parser.add_argument('--passthrough-node', action='store_true', help=argparse.SUPPRESS)
    return parser


def main(argv=None) -> int:
    """Run every (rate, pipeline), print the table, write bench_ros.json."""
    args = build_parser().parse_args(argv)
    if args.passthrough_node:
        return run_passthrough()
    duration = 3.0 if args.quick else args.duration
    results = {}
    for rate in args.rates:
        for pipeline in PIPELINES:
            print(f'[bench ros] {pipeline} at {rate:g} Hz for {duration:g} s', file=sys.stderr,
                  flush=True)
            results[f'{pipeline}@{rate:g}'] = measure(pipeline, rate, duration, args.domain_id)
    report = {'duration_s': duration, 'results': results}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench_ros.json').write_text(json.dumps(report, indent=2))
    print(format_table(results, args.rates))
    return 0


def node_commands(pipeline, rate):
    """Return the command lines of the pipeline's processes."""
    share = Path(sys.prefix) / 'share' / 'flmpc_ros' / 'config'
    sim = processes.node_command(processes.installed_executable('sim_node'), params={
        'rate_hz': 1000.0, 'state_rate_hz': float(rate), 'scenario': 'case2'})
    reference = processes.node_command(processes.installed_executable('reference'),
                                       params={'scenario': 'case2'})
    if pipeline == 'controller':
        under_test = processes.node_command(
            processes.installed_executable('controller'), params_file=share / 'flmpc.yaml',
            params={'loop_mode': 'per_state', 'ts': 1.0 / rate, 'state_timeout_s': 0.5})
    else:
        under_test = [sys.executable, '-m', 'flmpc_ros.bench_ros', '--passthrough-node']
    return {'sim_node': sim, 'reference': reference, pipeline: under_test}


def measure(pipeline, rate, duration, domain_id):
    """Run one pipeline and return its latency, cadence and CPU figures."""
    import os
    os.environ.update(processes.ros_environment(domain_id))  # this process too: LOCALHOST
    import rclpy
    procs = {name: processes.start_process(command, domain_id)
             for name, command in node_commands(pipeline, rate).items()}
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=domain_id)
        probe = _Probe(context)
        probe.spin_for(WARMUP_S)
        cpu_start, wall_start = processes.cpu_seconds(procs[pipeline].pid), time.monotonic()
        probe.start_window()
        probe.spin_for(duration)
        probe.stop_window()
        probe.spin_for(min(0.5, 20.0 / rate))  # let the answers to the last states arrive
        cpu = (processes.cpu_seconds(procs[pipeline].pid) - cpu_start) / \
            (time.monotonic() - wall_start)
        return probe.figures(rate, cpu)
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
        processes.stop_processes(procs.values())


class _Probe:
    """The measuring node: state and torque receive times, keyed by header stamp."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import Imu
        self.node = Node('bench_probe', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.states, self.torques, self.window, self.solver_p99 = {}, {}, None, None
        self.node.create_subscription(Imu, topics.STATE_IMU, self._on_state,
                                      topics.qos(topics.STATE_IMU))
        self.node.create_subscription(WrenchStamped, topics.TORQUE_COMMAND, self._on_torque,
                                      topics.qos(topics.TORQUE_COMMAND))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                      topics.qos(topics.DIAGNOSTICS))

    @staticmethod
    def _key(msg):
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def _on_state(self, msg):
        if self.window == 'open':
            self.states[self._key(msg)] = time.monotonic()

    def _on_torque(self, msg):
        # kept whatever the order: the answer can reach this node before the state does
        self.torques.setdefault(self._key(msg), time.monotonic())

    def _on_diagnostics(self, msg):
        for status in msg.status:
            for value in status.values:
                if value.key == 'solve_ms_p99':
                    self.solver_p99 = float(value.value)

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def start_window(self):
        self.window = 'open'

    def stop_window(self):
        self.window = 'closed'

    def figures(self, rate, cpu):
        period = 1.0 / rate
        latency = np.array([self.torques[k] - t for k, t in self.states.items()
                            if k in self.torques]) * 1e3
        missed = len(self.states) - latency.size
        return {
            'states': len(self.states), 'answered': int(latency.size), 'missed': int(missed),
            'late': int(np.count_nonzero(latency > period * 1e3)),
            'latency_ms': _percentiles(latency),
            'cpu_percent': 100.0 * cpu, 'solver_p99_ms': self.solver_p99,
        }


def _percentiles(values):
    if values.size == 0:
        return {'p50': None, 'p99': None, 'max': None}
    return {'p50': float(np.percentile(values, 50)), 'p99': float(np.percentile(values, 99)),
            'max': float(values.max())}


def run_passthrough() -> int:
    """Answer every state with a zero torque carrying its stamp, as fast as possible."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import Imu
    rclpy.init()
    node = rclpy.create_node('passthrough')
    publisher = node.create_publisher(WrenchStamped, topics.TORQUE_COMMAND,
                                      topics.qos(topics.TORQUE_COMMAND))

    def answer(msg):
        command = WrenchStamped()
        command.header = msg.header
        publisher.publish(command)
    node.create_subscription(Imu, topics.STATE_IMU, answer, topics.qos(topics.STATE_IMU))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def format_table(results, rates) -> str:
    """Format latency, cadence and CPU per rate, controller beside the DDS floor."""
    lines = [f'{"run":<22} {"p50 ms":>8} {"p99 ms":>8} {"max ms":>8} {"missed":>7} '
             f'{"late":>5} {"cpu %":>6} {"solver p99":>10}']
    for name, figures in results.items():
        lat = figures['latency_ms']
        solver = figures['solver_p99_ms']
        lines.append(
            f'{name:<22} {_fmt(lat["p50"])} {_fmt(lat["p99"])} {_fmt(lat["max"])} '
            f'{figures["missed"]:>7} {figures["late"]:>5} {figures["cpu_percent"]:>6.1f} '
            f'{"-" if solver is None else f"{solver:.3f}":>10}')
    for rate in rates:
        ctrl, floor = results[f'controller@{rate:g}'], results[f'passthrough@{rate:g}']
        if ctrl['latency_ms']['p99'] is not None and floor['latency_ms']['p99'] is not None:
            extra = ctrl['latency_ms']['p99'] - floor['latency_ms']['p99']
            lines.append(f'{rate:g} Hz: controller p99 - DDS floor p99 = {extra:.3f} ms; '
                         f'target p99 <= solver p99 + 0.5 ms: '
                         f'{_verdict(ctrl)}; missed cycles: {ctrl["missed"]}')
    return '\n'.join(lines)


def _verdict(figures):
    solver, p99 = figures['solver_p99_ms'], figures['latency_ms']['p99']
    if solver is None or p99 is None:
        return 'not measured'
    return f'{p99:.3f} vs {solver + 0.5:.3f} -> ' + ('met' if p99 <= solver + 0.5 else 'MISSED')


def _fmt(value):
    return f'{"-":>8}' if value is None else f'{value:>8.3f}'


if __name__ == '__main__':
    sys.exit(main())
