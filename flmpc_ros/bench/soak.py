"""
flmpc-bench soak: the full loop at 100 Hz for minutes, watching for slow faults.

Separate processes on a private ROS domain, LOCALHOST only, MAVLink on 127.0.0.1::

    sim_node (RK4 at 1 kHz, real time) -> controller (timer, ts 0.01) -> mavlink_bridge
    reference (case-2 setpoints)        ->                                -> UDP peer

The peer is a minimal autopilot written here (pymavlink): it sends a heartbeat
(armed, offboard) every second and its attitude (level, at rest) at 100 Hz, and counts
the SET_ATTITUDE_TARGET it receives. Without the attitude the bridge would stream
nothing: it sends only while it has a fresh state from the autopilot (the stream rule).
This process subscribes to the torque and /diagnostics and reports:

- the RSS growth of each process, from /proc, from the end of the warm-up (``WARMUP_S``
  after the first torque reached this probe: the loop runs) to the end: start-up and the
  first steps allocate tens of MB (imports, the compiled kernels, the middleware's pools),
  on a loaded machine well after the processes started, and that is not a leak;
- cycles later than Ts: intervals between the controller's torque publications (their
  DDS source timestamps, so this probe's own scheduling does not count) above 1.5 Ts
  and above 2 Ts; the intervals as received here beside them;
- the latency, the publication of a torque minus its header stamp (the stamp of the
  state it answers: the state's age when its torque went out), and its maximum;
- solver failures and non-finite outputs from the controller's diagnostics and the
  torques themselves; the SET_ATTITUDE_TARGET rate at the peer.

Each figure is judged against its recorded budget (``flmpc_ros.bench.budgets``:
SOAK_BUDGETS), reported as met or MISSED; the exit status is 1 when one is missed.
"""

import argparse
import json
import math
import os
from pathlib import Path
import socket
import sys
import tempfile
import threading
import time

from flmpc_ros.bench.budgets import format_verdicts, SOAK_BUDGETS, verdicts
from flmpc_ros.bench.stats import percentiles
from flmpc_ros.ros import processes, realtime, topics, wiring
from flmpc_ros.ros.messages import stamp_s
import numpy as np

WARMUP_S = 10.0  # of a running loop: the leak measure and the cadence window start here
START_TIMEOUT_S = 60.0  # for the loop's first torque
RSS_SAMPLE_S = 5.0
TS = 0.01
BRIDGE_RATE_HZ = 50.0
ATTITUDE_PERIOD_S = 0.01  # the peer's ATTITUDE_QUATERNION, as PX4 streams it at 100 Hz


def build_parser():
    """Build the command-line parser of ``flmpc-bench soak``."""
    parser = argparse.ArgumentParser(prog='flmpc-bench soak', description=__doc__.split('\n')[1])
    parser.add_argument('--minutes', type=float, default=10.0, help='measured minutes')
    parser.add_argument('--domain-id', type=int, default=89)
    parser.add_argument('--fifo-priority', type=int, default=0, metavar='P',
                        help="raise the controller's loop thread to SCHED_FIFO P (its "
                             'fifo_priority parameter; the middleware threads stay normal); '
                             '0: the normal scheduler (default)')
    parser.add_argument('--out', default='out/bench')
    return parser


def main(argv=None) -> int:
    """Run the soak, print the figures, write bench_soak.json; 1 when a target is missed."""
    args = build_parser().parse_args(argv)
    if args.fifo_priority and not realtime.fifo_permitted(args.fifo_priority):
        print('flmpc-bench soak: SCHED_FIFO is not permitted here',
              file=sys.stderr)
        return 2
    report = soak(60.0 * args.minutes, args.domain_id, args.fifo_priority)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench_soak.json').write_text(json.dumps(report, indent=2))
    print(format_report(report))
    return 0 if all(report['targets'].values()) else 1


class MinimalPeer:
    """A UDP autopilot: heartbeats and attitude out, SET_ATTITUDE_TARGET counted (127.0.0.1)."""

    def __init__(self, bridge_port: int):
        from pymavlink.dialects.v20 import common as mavlink
        self._mavlink = mavlink
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind(('127.0.0.1', 0))
        self._socket.settimeout(ATTITUDE_PERIOD_S / 2.0)
        self._address = ('127.0.0.1', bridge_port)
        self._tx = mavlink.MAVLink(self, 1, 1)
        self._rx = mavlink.MAVLink(None)
        self.targets = 0
        self.non_finite = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='soak-peer', daemon=True)
        self._thread.start()

    def write(self, data: bytes) -> None:
        """Send a packed MAVLink frame to the bridge (pymavlink's file interface)."""
        try:
            self._socket.sendto(data, self._address)
        except OSError:
            pass  # the bridge is not listening yet

    def _heartbeat(self):
        m = self._mavlink
        self._tx.heartbeat_send(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4,
            m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m.MAV_MODE_FLAG_SAFETY_ARMED,
            6 << 16, m.MAV_STATE_ACTIVE)  # PX4 OFFBOARD

    def _run(self):
        next_heartbeat = next_attitude = 0.0
        started = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_heartbeat:
                self._heartbeat()
                next_heartbeat = now + 1.0
            if now >= next_attitude:
                self._tx.attitude_quaternion_send(
                    int(1e3 * (now - started)), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                next_attitude = now + ATTITUDE_PERIOD_S
            try:
                data = self._socket.recv(65536)
            except (socket.timeout, OSError):
                continue
            for msg in self._rx.parse_buffer(data) or []:
                if msg.get_type() == 'SET_ATTITUDE_TARGET':
                    self.targets += 1
                    if not all(math.isfinite(v) for v in msg.q):
                        self.non_finite += 1

    def close(self):
        """Stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._socket.close()


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def node_commands(bridge_port: int, params_dir: Path, priority: int = 0) -> dict:
    """Return the command lines of the soak's processes (the launch files' nodes)."""
    loop = wiring.updated(wiring.closed_loop('case2', controller_fifo_priority=priority), {
        'sim_node': {'rate_hz': 1000.0, 'state_rate_hz': 250.0},
        'controller': {'loop_mode': 'timer', 'ts': TS}})
    bridge = wiring.mavlink_bridge('px4', f'udpin:127.0.0.1:{bridge_port}').with_overrides(
        {'rate_hz': BRIDGE_RATE_HZ})
    return wiring.command_lines(loop + (bridge,),
                                processes.installed_executable('sim_node').parent, params_dir)


class _Probe:
    """Torque receive times and stamps, and the controller's diagnostics."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.node = Node('soak_probe', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.recording = False
        self.running = False  # a torque has arrived
        self.arrivals, self.published, self.latencies = [], [], []
        self.non_finite = 0
        self.out_of_bounds = 0
        self.diagnostics = {}
        self.node.create_subscription(WrenchStamped, topics.TORQUE_COMMAND, self._on_torque,
                                      topics.qos(topics.TORQUE_COMMAND))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                      topics.qos(topics.DIAGNOSTICS))

    def _on_torque(self, msg, info):
        self.running = True
        if not self.recording:
            return
        now = time.monotonic()
        t = msg.wrench.torque
        torque = (t.x, t.y, t.z)
        if not all(math.isfinite(v) for v in torque):
            self.non_finite += 1
        elif max(abs(v) for v in torque) > 1.0 + 1e-9:
            self.out_of_bounds += 1
        self.arrivals.append(now)
        published = info['source_timestamp'] * 1e-9
        self.published.append(published)
        stamp = stamp_s(msg.header.stamp)
        self.latencies.append(published - stamp)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.endswith('attitude controller'):
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)


def soak(duration_s: float, domain_id: int, priority: int = 0) -> dict:
    """Run the loop for ``duration_s`` after a warm-up and return the figures."""
    os.environ.update(processes.ros_environment(domain_id))  # this process too: LOCALHOST
    import rclpy
    bridge_port = _free_udp_port()
    params_dir = Path(tempfile.mkdtemp(prefix='flmpc-soak-params-'))
    procs = {name: processes.start_process(command, domain_id)
             for name, command in node_commands(bridge_port, params_dir, priority).items()}
    peer = MinimalPeer(bridge_port)
    context = rclpy.Context()
    try:
        rclpy.init(context=context, domain_id=domain_id)
        probe = _Probe(context)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not probe.running and time.monotonic() < deadline:
            probe.spin_for(0.1)
        probe.spin_for(WARMUP_S)
        dead = [name for name, proc in procs.items() if proc.poll() is not None]
        if dead:
            raise RuntimeError(f'exited during warm-up: {dead}\n' + '\n'.join(
                processes.read_log(procs[name]) for name in dead))
        rss_start = {name: processes.rss_bytes(proc.pid) for name, proc in procs.items()}
        rss_max = dict(rss_start)
        samples = {name: [] for name in procs}  # (seconds since start, RSS) every 5 s
        failures_start = int(probe.diagnostics.get('solver_failures', 0))
        safe_start = int(probe.diagnostics.get('safe_output_count', 0))
        targets_start, started = peer.targets, time.monotonic()
        load = [os.getloadavg()[0]]  # the machine's load: the cadence depends on it
        probe.recording = True
        while time.monotonic() - started < duration_s:
            probe.spin_for(min(RSS_SAMPLE_S, duration_s - (time.monotonic() - started)))
            load.append(os.getloadavg()[0])
            for name, proc in procs.items():
                if proc.poll() is None:
                    rss = processes.rss_bytes(proc.pid)
                    rss_max[name] = max(rss_max[name], rss)
                    samples[name].append((round(time.monotonic() - started, 1), rss))
        probe.recording = False
        elapsed = time.monotonic() - started
        alive = {name: proc.poll() is None for name, proc in procs.items()}
        rss_end = {name: processes.rss_bytes(proc.pid) if alive[name] else None
                   for name, proc in procs.items()}
        probe.spin_for(0.5)  # one more diagnostics report
        report = _figures(probe, peer, rss_start, rss_end, rss_max, alive, elapsed,
                          failures_start, peer.targets - targets_start, priority)
        report['safe_outputs_in_window'] = report['safe_output_count'] - safe_start
        report['rss_samples'] = samples
        report['load_average_1min'] = {'start': load[0], 'mean': float(np.mean(load)),
                                       'max': max(load)}
        return report
    finally:
        peer.close()
        if context.ok():
            rclpy.shutdown(context=context)
        processes.stop_processes(procs.values())


def _figures(probe, peer, rss_start, rss_end, rss_max, alive, elapsed, failures_start,
             targets, priority=0) -> dict:
    intervals = np.diff(np.sort(np.asarray(probe.published)))
    received_intervals = np.diff(np.asarray(probe.arrivals))
    latencies = np.asarray(probe.latencies) * 1e3
    growth = {name: None if rss_end[name] is None else rss_end[name] - rss_start[name]
              for name in rss_start}
    diagnostics = probe.diagnostics
    failures = int(diagnostics.get('solver_failures', 0)) - failures_start
    non_finite = probe.non_finite + int(diagnostics.get('non_finite_outputs', 0)) \
        + peer.non_finite
    report = {
        'duration_s': elapsed,
        'alive': alive,
        'rss_start_bytes': rss_start, 'rss_end_bytes': rss_end, 'rss_max_bytes': rss_max,
        'rss_growth_bytes': growth,
        'torques': len(probe.arrivals),
        'torque_rate_hz': len(probe.arrivals) / elapsed,
        'loop_rate_hz': 1.0 / TS,
        'bridge_rate_hz': BRIDGE_RATE_HZ,
        'fifo_priority': priority,
        'interval_ms': percentiles(intervals * 1e3),
        'received_interval_ms': percentiles(received_intervals * 1e3),
        'cycles_later_than_1_5_ts': int(np.count_nonzero(intervals > 1.5 * TS)),
        'cycles_later_than_2_ts': int(np.count_nonzero(intervals > 2.0 * TS)),
        'latency_ms': percentiles(latencies),
        'solver_failures': failures,
        'non_finite_outputs': non_finite,
        'torques_out_of_bounds': probe.out_of_bounds,
        'set_attitude_target_rate_hz': targets / elapsed,
        'safe_output_count': int(diagnostics.get('safe_output_count', 0)),
        'rejected_inputs': {key: int(value) for key, value in diagnostics.items()
                            if key.startswith('rejected_inputs')},
    }
    # the recorded budgets (flmpc_ros.bench.budgets), met or MISSED
    report['targets'] = verdicts(SOAK_BUDGETS, report)
    return report


def _triple(figures) -> str:
    return ', '.join(f'{key} ' + ('-' if figures[key] is None else f'{figures[key]:.3f}')
                     for key in ('p50', 'p99', 'max'))


def format_report(report) -> str:
    """Format the soak figures and the verdict of each target."""
    lines = [f'soak: {report["duration_s"]:.0f} s, {report["torques"]} torques '
             f'({report["torque_rate_hz"]:.1f} Hz), SET_ATTITUDE_TARGET at '
             f'{report["set_attitude_target_rate_hz"]:.1f} Hz']
    for name, growth in report['rss_growth_bytes'].items():
        start = report['rss_start_bytes'][name] / 2 ** 20
        shown = 'exited' if growth is None else f'{growth / 2 ** 20:+.2f} MB'
        lines.append(f'  rss {name:<15} {start:8.1f} MB start, growth {shown}')
    interval, latency = report['interval_ms'], report['latency_ms']
    lines.append(f'  controller fifo priority: {report.get("fifo_priority", 0)}')
    if 'load_average_1min' in report:
        load = report['load_average_1min']
        lines.append(f'  load average (1 min): {load["start"]:.2f} at start, '
                     f'{load["mean"]:.2f} mean, {load["max"]:.2f} max')
    lines.append(f'  torque interval ms (published): {_triple(interval)}; as received here: '
                 f'{_triple(report["received_interval_ms"])}')
    lines.append(f'  cycles later than 1.5 Ts: {report["cycles_later_than_1_5_ts"]}, '
                 f'later than 2 Ts: {report["cycles_later_than_2_ts"]}')
    lines.append(f'  latency (torque published - state stamp) ms: {_triple(latency)}')
    lines.append(f'  solver failures {report["solver_failures"]}, non-finite outputs '
                 f'{report["non_finite_outputs"]}, out of bounds '
                 f'{report["torques_out_of_bounds"]}, safe outputs '
                 f'{report["safe_output_count"]} since start-up, '
                 f'{report["safe_outputs_in_window"]} in the window; rejected inputs '
                 f'{report["rejected_inputs"]}')
    lines += format_verdicts(report['targets'])
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
