"""
flmpc-bench ros --fifo-loops N: N closed loops at once, each controller asking for SCHED_FIFO.

Each loop is what ``closed_loop.launch.py namespace:=/loopK controller_fifo_priority:=P``
starts (``wiring.closed_loop``): sim_node, the controller (timer, ts from
config/flmpc.yaml) and the reference, in its own namespace, all on one private domain.
The controller raises its own executor thread to SCHED_FIFO, or refuses to when the
host has no core to spare (``flmpc_ros.ros.realtime``). Measured:

- each controller's torque rate from the DDS source timestamps of its torques, against
  1 / ts (target: >= 95 %);
- how many of each controller's threads run under SCHED_FIFO (1: its loop only; 0:
  refused, on the normal scheduler) and what it logged about it;
- whether the machine stays responsive: the worst lateness of this process's own
  10 ms waits over the window;
- SIGINT to every process of each loop at once, as Ctrl-C to its launch: the time until
  the loop's last process exited (target: <= 5 s).
"""

import json
import os
from pathlib import Path
import signal
import sys
import tempfile
import time

from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import processes, realtime, topics, wiring
import numpy as np

WARMUP_S = 5.0
START_TIMEOUT_S = 60.0
STOP_TARGET_S = 5.0
RATE_TARGET = 0.95
DRAIN_WAITS = 50   # waits per probe cycle at most, to take what queued meanwhile


def _loop_commands(count: int, priority: int, work: Path) -> dict:
    """Return {(loop, node): command line} of ``count`` namespaced closed loops."""
    lib = processes.installed_executable('sim_node').parent
    commands = {}
    for index in range(1, count + 1):
        specs = wiring.closed_loop('case2', namespace=f'/loop{index}',
                                   controller_fifo_priority=priority)
        for name, command in wiring.command_lines(specs, lib, work / f'loop{index}').items():
            commands[(index, name)] = command
    return commands


def measure_fifo_loops(count: int, priority: int, duration: float, domain_id: int) -> dict:
    """Run ``count`` loops for ``duration`` s and stop them; return the figures."""
    os.environ.update(processes.ros_environment(domain_id))
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.node import Node
    from flmpc_ros.ros.executor import ControlExecutor
    ts = float(read_parameter_file(Path(config_dir()) / 'flmpc.yaml')['ts'])
    work = Path(tempfile.mkdtemp(prefix='flmpc-bench-fifo-loops-'))
    procs = {}
    # one loop after another, as a user starts launches: each controller decides on
    # SCHED_FIFO from what already runs
    for key, command in _loop_commands(count, priority, work).items():
        procs[key] = processes.start_process(command, domain_id,
                                             work / f'loop{key[0]}-{key[1]}.log')
    published = {index: [] for index in range(1, count + 1)}
    context = rclpy.Context()
    lateness = []
    load = [os.getloadavg()[0]]
    try:
        rclpy.init(context=context, domain_id=domain_id)
        node = Node('fifo_loops_probe', context=context)
        executor = ControlExecutor(context=context)
        executor.add_node(node)
        recording, seen = {'on': False}, set()

        def on_torque(index):
            def record(msg, info):
                seen.add(index)
                if recording['on']:
                    published[index].append(info['source_timestamp'] * 1e-9)
            return record
        for index in published:
            node.create_subscription(WrenchStamped, f'/loop{index}/{topics.TORQUE_COMMAND}',
                                     on_torque(index), topics.qos(topics.TORQUE_COMMAND))
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and len(seen) < count:  # every loop running
            executor.spin_once(timeout_sec=0.05)
        end = time.monotonic() + WARMUP_S
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        recording['on'] = True
        started = time.monotonic()
        while time.monotonic() - started < duration:
            before = time.monotonic()
            time.sleep(0.01)
            lateness.append(time.monotonic() - before - 0.01)
            # a wait takes one message per subscription: take until nothing is left, or
            # this probe's own cadence (10 ms plus its lateness) would be the rate measured
            for _ in range(DRAIN_WAITS):
                taken = sum(map(len, published.values()))
                executor.spin_once(timeout_sec=0.0)
                if sum(map(len, published.values())) == taken:
                    break
            if len(lateness) % 500 == 0:
                load.append(os.getloadavg()[0])
        recording['on'] = False
        threads = {index: realtime.fifo_threads(procs[(index, 'controller')].pid)
                   for index in published}
    finally:
        if context.ok():
            rclpy.shutdown(context=context)
    stop_s = _interrupt_loops(procs, count)
    logs = {index: processes.read_log(procs[(index, 'controller')]) for index in published}
    processes.stop_processes(procs.values())
    loops = {}
    for index, times in published.items():
        times = np.sort(np.asarray(times))
        rate = (times.size - 1) / (times[-1] - times[0]) if times.size > 1 else 0.0
        loops[f'loop{index}'] = {
            'torque_rate_hz': float(rate), 'rate_fraction': float(rate * ts),
            'fifo_threads': threads[index],
            'scheduler_log': [line.split(']: ', 1)[-1] for line in logs[index].splitlines()
                              if 'SCHED_FIFO' in line][:2],
            'sigint_exit_s': stop_s[index]}
    return {'loops': loops, 'fifo_priority': priority, 'ts_s': ts, 'duration_s': duration,
            'cores': realtime.usable_cores(),
            'probe_wait_lateness_ms': {'p99': float(np.percentile(lateness, 99) * 1e3),
                                       'max': float(np.max(lateness) * 1e3)},
            'load_average_1min': {'start': load[0], 'max': max(load),
                                  'mean': float(np.mean(load))},
            'logs': str(work)}


def _interrupt_loops(procs: dict, count: int) -> dict:
    """SIGINT every process at once; return {loop: seconds until its last one exited}."""
    started = time.monotonic()
    for proc in procs.values():
        try:
            os.killpg(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    exited = {}
    deadline = started + 3 * STOP_TARGET_S
    while len(exited) < len(procs) and time.monotonic() < deadline:
        for key, proc in procs.items():
            if key not in exited and proc.poll() is not None:
                exited[key] = time.monotonic() - started
        time.sleep(0.01)
    return {index: max((exited.get(key, float('inf')) for key in procs if key[0] == index))
            for index in range(1, count + 1)}


def verdicts(report) -> dict:
    """Return each loop's two targets: >= 95 % of its rate, ended by SIGINT within 5 s."""
    results = {}
    for name, loop in report['loops'].items():
        results[f'{name} torque >= 95 % of 1 / ts'] = loop['rate_fraction'] >= RATE_TARGET
        results[f'{name} SIGINT exit <= {STOP_TARGET_S:g} s'] = \
            loop['sigint_exit_s'] <= STOP_TARGET_S
    return results


def format_fifo_loops(report) -> str:
    """Format the loops' rates, schedulers and stop times, and the verdicts."""
    load = report['load_average_1min']
    lines = [f'{len(report["loops"])} loops, controller_fifo_priority '
             f'{report["fifo_priority"]}, {report["cores"]} cores, '
             f'{report["duration_s"]:g} s; load average {load["start"]:.2f} at start, '
             f'{load["mean"]:.2f} mean, {load["max"]:.2f} max; this process\'s 10 ms waits '
             f'late by p99 {report["probe_wait_lateness_ms"]["p99"]:.1f} ms, max '
             f'{report["probe_wait_lateness_ms"]["max"]:.1f} ms']
    for name, loop in report['loops'].items():
        lines.append(f'  {name}: torque {loop["torque_rate_hz"]:.1f} Hz '
                     f'({100 * loop["rate_fraction"]:.1f} % of 1 / ts), FIFO threads '
                     f'{loop["fifo_threads"]}, SIGINT to exit {loop["sigint_exit_s"]:.2f} s; '
                     + ' | '.join(loop['scheduler_log']))
    for target, met in verdicts(report).items():
        lines.append(f'  {target}: ' + ('met' if met else 'MISSED'))
    return '\n'.join(lines)


def main_fifo_loops(args) -> int:
    """Run ``args.fifo_loops`` loops; print and write bench_ros_fifo_loops.json."""
    priority = max(p for p in args.fifo_priority) if args.fifo_priority else 50
    duration = 10.0 if args.quick else args.duration
    print(f'[bench ros] {args.fifo_loops} loops at SCHED_FIFO {priority} for {duration:g} s',
          file=sys.stderr, flush=True)
    report = measure_fifo_loops(args.fifo_loops, priority or 50, duration, args.domain_id)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench_ros_fifo_loops.json').write_text(json.dumps(report, indent=2))
    print(format_fifo_loops(report))
    return 0 if all(verdicts(report).values()) else 1
