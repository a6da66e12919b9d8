"""
flmpc-bench ros --peer-churn: whether a departing subscriber can hold up the torque.

The closed loop runs as in ``flmpc-bench ros`` (sim_node at 1 kHz publishing the state at
the rate under test, the controller in ``per_state`` mode with ts = 1 / rate, the
reference), on the normal scheduler. Beside it, subscriber processes to every output of
the loop (the state, the true state, the torque, the attitude and rate targets, the
setpoint and /diagnostics) are started one after another, each killed a few seconds
later, by SIGKILL and SIGINT in turn: what a user's ``ros2 topic echo`` does all day.
The subscribers are plain rclpy processes with the environment a user has (the ROS
LOCALHOST rule, Fast DDS's own transports), never the package's Fast DDS profile.

Reported per rate:

- the worst publish block: the longest publish call of the controller's loop, from the
  controller's own log (it logs and counts every publish that blocks the loop for more
  than Ts) and its ``publish_stall_max_s`` diagnostic; none logged means none > Ts;
- the worst torque gap as the plant receives it: this process subscribes to the torque
  with the plant's QoS (as sim_node does) and takes the longest interval between
  receipts; beside it the longest interval between the torques' DDS source timestamps
  (when the controller published them) and between the states' (when sim_node
  published them), which tell a block in the middleware from a starved process; and the
  longest interval between the torques' middleware receipts in this process (Fast DDS's
  reception timestamp), which tells the delivery from this Python probe's own scheduling;
- the kills by signal, and the load average over the run.

``--fastdds-profile``: the loop's processes (and this probe, a stand-in for the plant)
run with that Fast DDS XML profile (``none``: Fast DDS as rmw_fastrtps sets it up under
the LOCALHOST rule, shared memory included); the default is the package's profile,
``config/fastdds_loopback_udp.xml``, which the nodes load by themselves
(``node_runner.use_fastdds_profile``).
"""

import json
import os
from pathlib import Path
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

from flmpc_ros.bench.stats import percentiles
from flmpc_ros.ros import processes, topics
import numpy as np

CHURN_RATES_HZ = (100.0, 500.0)
CHURN_PERIOD_S = 3.0     # a subscriber lives this long (start-up included), then is killed
CHURN_PAUSE_S = 0.5      # between a kill and the next start
ANSWER_TIMEOUT_S = 30.0
WARMUP_S = 3.0
PROFILE_VARIABLE = 'FLMPC_FASTDDS_PROFILE'
STALL_LINE = re.compile(r'(\S+) publish blocked the loop for ([0-9.]+) s')


def churn_topics():
    """Return (topic, message type) of every output of the closed loop."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
    from sensor_msgs.msg import Imu
    return ((topics.STATE_IMU, Imu), (topics.TRUE_STATE_IMU, Imu),
            (topics.TORQUE_COMMAND, WrenchStamped),
            (topics.ATTITUDE_TARGET, QuaternionStamped), (topics.RATE_TARGET, Vector3Stamped),
            (topics.SETPOINT_EULER, Vector3Stamped), (topics.DIAGNOSTICS, DiagnosticArray))


def run_churn_subscriber() -> int:
    """Subscribe to every output of the loop and take messages until stopped."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    rclpy.init()
    node = rclpy.create_node('churn_subscriber')
    for topic, msg_type in churn_topics():
        node.create_subscription(msg_type, topic, lambda msg: None, topics.qos(topic))
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def profile_environment(profile) -> dict:
    """
    Return the environment that makes a process load the Fast DDS XML ``profile``.

    Under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST rmw_fastrtps sets the participant's
    transports itself (UDPv4 on 127.0.0.1 and shared memory) over any profile, so the
    range is left to the system default and the profile confines the participant to
    the loopback interface instead. ``profile`` None: Fast DDS as rmw_fastrtps sets it up
    (``FLMPC_FASTDDS_PROFILE=none`` tells the package's nodes not to load their own).
    """
    if profile is None:
        return {PROFILE_VARIABLE: 'none'}
    path = str(Path(profile).resolve())
    return {PROFILE_VARIABLE: path, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
            'FASTRTPS_DEFAULT_PROFILES_FILE': path}


def default_profile() -> Path:
    """Return the package's Fast DDS profile (config/fastdds_loopback_udp.xml)."""
    from flmpc_ros.core.config import config_dir
    return Path(config_dir()) / 'fastdds_loopback_udp.xml'


class Churner:
    """Start subscriber processes one after another and kill each, SIGKILL and SIGINT in turn."""

    def __init__(self, domain_id: int, period_s: float = CHURN_PERIOD_S):
        self.domain_id, self.period_s = domain_id, period_s
        self.kills = {'SIGKILL': 0, 'SIGINT': 0}
        self.started = 0
        self.subscriber_shared_memory = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='churn', daemon=True)

    def start(self):
        """Start churning in a thread of this process."""
        self._thread.start()

    def stop(self):
        """Stop churning (the last subscriber is killed too)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2 * self.period_s + 10.0)

    def _run(self):
        # a user's process: the LOCALHOST rule and Fast DDS's own transports, no profile
        command = ['env', '-u', 'FASTRTPS_DEFAULT_PROFILES_FILE', '-u', PROFILE_VARIABLE,
                   'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST',
                   sys.executable, '-m', 'flmpc_ros.bench.ros', '--churn-subscriber']
        signals = (signal.SIGKILL, signal.SIGINT)
        while not self._stop.is_set():
            proc = processes.start_process(command, self.domain_id,
                                           log_path=Path(os.devnull))
            self.started += 1
            if self.started == 1:
                self._stop.wait(self.period_s)
                self.subscriber_shared_memory = _maps_shared_memory(proc.pid)
            self._stop.wait(self.period_s)
            sig = signals[self.started % 2]
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
            self.kills[sig.name] += 1
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                processes.stop_processes([proc])
            self._stop.wait(CHURN_PAUSE_S)


class _PlantProbe:
    """Torque and state receipts: receive time here, DDS source time at the publisher."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.node import Node
        from sensor_msgs.msg import Imu
        from flmpc_ros.ros.executor import ControlExecutor
        self.node = Node('churn_plant_probe', context=context)
        self.executor = ControlExecutor(context=context)
        self.executor.add_node(self.node)
        self.recording = False
        self.torque_received, self.torque_published, self.state_published = [], [], []
        self.torque_delivered = []  # the middleware's receipt (s, system clock)
        self.report = {}
        # the plant's own QoS for the torque (sim_node's subscription)
        self.node.create_subscription(WrenchStamped, topics.TORQUE_COMMAND, self._on_torque,
                                      topics.qos(topics.TORQUE_COMMAND))
        self.node.create_subscription(Imu, topics.STATE_IMU, self._on_state,
                                      topics.qos(topics.STATE_IMU))
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                      self._on_diagnostics, topics.qos(topics.DIAGNOSTICS))

    def _on_torque(self, msg, info):
        if self.recording:
            self.torque_received.append(time.monotonic())
            self.torque_published.append(info['source_timestamp'] * 1e-9)
            self.torque_delivered.append(info['received_timestamp'] * 1e-9)
        self.answering = True

    def _on_state(self, msg, info):
        if self.recording:
            self.state_published.append(info['source_timestamp'] * 1e-9)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.endswith('attitude controller'):
                self.report = {kv.key: kv.value for kv in status.values}

    answering = False

    def spin_for(self, seconds):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until_answering(self, timeout) -> bool:
        deadline = time.monotonic() + timeout
        while not self.answering and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return self.answering


def _max_gap(times, sort=False) -> float:
    values = np.asarray(times, dtype=float)
    if sort:
        values = np.sort(values)
    return float(np.max(np.diff(values))) if values.size > 1 else float('nan')


def logged_stalls(log_text: str) -> list:
    """Return (topic, seconds) of every publish the controller logged as blocking its loop."""
    return [(topic, float(seconds)) for topic, seconds in STALL_LINE.findall(log_text)]


def measure_churn(rate: float, duration: float, domain_id: int, profile=None,
                  period_s: float = CHURN_PERIOD_S) -> dict:
    """Run the loop at ``rate`` for ``duration`` s of churn; return the figures."""
    from flmpc_ros.bench.ros import node_commands
    environment = profile_environment(profile)
    os.environ.update(processes.ros_environment(domain_id))  # this process too: LOCALHOST
    os.environ.update(environment)  # the probe stands in for the plant: as the loop runs
    import rclpy
    work = Path(tempfile.mkdtemp(prefix='flmpc-bench-churn-'))
    prefix = ['env', *(f'{key}={value}' for key, value in environment.items())]
    procs = {name: processes.start_process(prefix + command, domain_id,
                                           log_path=work / f'{name}.log')
             for name, command in node_commands('controller', rate,
                                                work / 'unused.json').items()}
    context = rclpy.Context()
    churner = Churner(domain_id, period_s)
    load = [os.getloadavg()[0]]
    try:
        rclpy.init(context=context, domain_id=domain_id)
        probe = _PlantProbe(context)
        if not probe.spin_until_answering(ANSWER_TIMEOUT_S):
            raise RuntimeError(f'the controller published no torque in {ANSWER_TIMEOUT_S:g} s')
        probe.spin_for(WARMUP_S)
        # whether the profile took effect: Fast DDS maps its shared-memory segments
        shared_memory = {name: _maps_shared_memory(proc.pid) for name, proc in procs.items()}
        stalls_before = len(logged_stalls(processes.read_log(procs['controller'])))
        probe.recording = True
        churner.start()
        started = time.monotonic()
        while time.monotonic() - started < duration:
            probe.spin_for(min(10.0, duration - (time.monotonic() - started)))
            load.append(os.getloadavg()[0])
        churner.stop()
        probe.spin_for(0.2)
        probe.recording = False
        probe.spin_for(1.2)  # one more diagnostics report
        elapsed = time.monotonic() - started
    finally:
        churner.stop()
        if context.ok():
            rclpy.shutdown(context=context)
        processes.stop_processes(procs.values())
    stalls = logged_stalls(processes.read_log(procs['controller']))[stalls_before:]
    ts = 1.0 / rate
    received = np.diff(np.asarray(probe.torque_received))
    return {
        'rate_hz': rate, 'ts_s': ts, 'duration_s': elapsed,
        'fastdds_profile': None if profile is None else str(profile),
        'subscribers_started': churner.started, 'kills': dict(churner.kills),
        'load_average_1min': {'start': load[0], 'max': max(load), 'mean': float(np.mean(load))},
        'shared_memory_mapped': {**shared_memory,
                                 'churn subscriber': churner.subscriber_shared_memory},
        'publish_blocks_over_ts': len(stalls),
        'publish_blocks_over_100ms': sum(seconds > 0.1 for _, seconds in stalls),
        'worst_publish_block_s': max((seconds for _, seconds in stalls), default=None),
        'publish_blocks_by_topic': _by_topic(stalls),
        'publish_stall_max_s_diagnostic': _float(probe.report.get('publish_stall_max_s')),
        'torques_received': len(probe.torque_received),
        'worst_torque_gap_received_s': float(received.max()) if received.size else None,
        'torque_gaps_received_over_2ts': int(np.count_nonzero(received > 2 * ts)),
        'torque_gap_received_ms': percentiles(received * 1e3),
        'worst_torque_gap_published_s': _max_gap(probe.torque_published, sort=True),
        'worst_torque_gap_delivered_s': _max_gap(probe.torque_delivered, sort=True),
        'worst_state_gap_published_s': _max_gap(probe.state_published, sort=True),
        'logs': str(work),
    }


def _maps_shared_memory(pid: int) -> bool:
    """Say whether process ``pid`` has a Fast DDS shared-memory segment mapped."""
    try:
        return '/dev/shm/fastrtps_' in Path(f'/proc/{pid}/maps').read_text()
    except OSError:
        return False


def _by_topic(stalls) -> dict:
    counts = {}
    for topic, _ in stalls:
        counts[topic] = counts.get(topic, 0) + 1
    return counts


def _delivered(figures) -> str:
    gap = figures.get('worst_torque_gap_delivered_s')
    return '' if gap is None else f'; as the middleware delivered it {gap * 1e3:.1f} ms'


def _float(text):
    return None if text is None else float(text)


def verdicts(figures) -> dict:
    """Return the issue's two targets: publish block <= Ts, received torque gap <= 2 Ts."""
    ts = figures['ts_s']
    block = figures['worst_publish_block_s']
    gap = figures['worst_torque_gap_received_s']
    return {'worst publish block <= Ts': block is None or block <= ts,
            'worst torque gap received <= 2 Ts': gap is not None and gap <= 2 * ts}


def format_churn(results) -> str:
    """Format the churn figures of each rate and the verdicts."""
    lines = []
    for figures in results:
        ts_ms = figures['ts_s'] * 1e3
        block = figures['worst_publish_block_s']
        load = figures['load_average_1min']
        lines.append(
            f'peer churn at {figures["rate_hz"]:g} Hz (Ts {ts_ms:g} ms), '
            f'{figures["duration_s"]:.0f} s, profile '
            f'{Path(figures["fastdds_profile"]).name if figures["fastdds_profile"] else "none"}'
            f': {figures["subscribers_started"]} subscribers, kills {figures["kills"]}, '
            f'load average {load["start"]:.2f} at start, {load["mean"]:.2f} mean, '
            f'{load["max"]:.2f} max')
        mapped = [name for name, yes in figures['shared_memory_mapped'].items() if yes]
        lines.append('  Fast DDS shared memory mapped in: ' + (', '.join(mapped) or 'none'))
        lines.append(
            f'  publish blocks > Ts: {figures["publish_blocks_over_ts"]} (> 100 ms: '
            f'{figures["publish_blocks_over_100ms"]}) '
            f'{figures["publish_blocks_by_topic"] or ""}; worst '
            + ('none > Ts' if block is None else f'{block * 1e3:.1f} ms'))
        gap = figures['torque_gap_received_ms']
        lines.append(
            f'  torque received: {figures["torques_received"]}, gap ms p50 {gap["p50"]:.2f} '
            f'p99 {gap["p99"]:.2f} max {gap["max"]:.2f}; gaps > 2 Ts: '
            f'{figures["torque_gaps_received_over_2ts"]}; worst gap of the published '
            f'{figures["worst_torque_gap_published_s"] * 1e3:.1f} ms, of the states '
            f'{figures["worst_state_gap_published_s"] * 1e3:.1f} ms'
            + _delivered(figures))
        for target, met in verdicts(figures).items():
            lines.append(f'  {target}: ' + ('met' if met else 'MISSED'))
    return '\n'.join(lines)


def main_churn(args) -> int:
    """Run the churn at each rate of ``args``; print and write bench_ros_churn.json."""
    profile = None if args.fastdds_profile == 'none' else \
        Path(args.fastdds_profile) if args.fastdds_profile else default_profile()
    duration = 10.0 if args.quick else args.duration
    results = []
    for rate in args.rates:
        print(f'[bench ros] peer churn at {rate:g} Hz for {duration:g} s', file=sys.stderr,
              flush=True)
        results.append(measure_churn(rate, duration, args.domain_id, profile,
                                     args.churn_period))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench_ros_churn.json').write_text(json.dumps(results, indent=2))
    print(format_churn(results))
    return 0 if all(all(verdicts(f).values()) for f in results) else 1
