"""
flmpc-closed-loop: one scenario over real DDS, with each node in its own process.

Usage: ``flmpc-closed-loop [--scenario NAME|FILE] [--controller NAME] [--domain-id N]
[--namespace NS] [--out DIR] [--realtime] [--timeout S] [--no-bag]`` (also
``python -m flmpc_ros.ros.closed_loop``).

It starts the installed executables ``sim_node``, ``controller`` and ``reference``
(``<prefix>/lib/flmpc_ros/``, found through the ament index) as separate processes on
``--domain-id`` (default: $ROS_DOMAIN_ID) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
and records, in a node of this process, the noise-free plant state (sim/true_imu), the
measurement the controller saw (state/imu), the setpoints and the torque commands.

Lockstep (default): sim_node owns /clock and advances one control period per torque
command whose stamp equals the state's; the controller runs ``loop_mode: per_state`` on
sim time, the reference answers every /clock and sim_node sends the state only after
that setpoint (``lockstep_wait_setpoint``). Start-up is gated too (sim_node waits for a
matched controller and for this recorder, the reference for its readers to acknowledge
a priming setpoint, this recorder for its inputs before it subscribes to the setpoint),
so no message of the run is lost and the result does not depend on wall-clock timing:
a run repeats bit for bit. (For references that change between steps this also needs
the controller to take a waiting setpoint before a waiting state: see
``sim_node.reference``.) ``--realtime`` runs everything against wall time
(sensor-data QoS, controller on its timer, sim_node started once the others are up):
results vary from run to run, the record starts when this process first hears
sim_node, and a controller tuned without delay compensation may not cope with the
delay that adds (docs/history.md#the-closed-loop-in-real-time).

The run stops at the scenario's duration (sim_node's ``max_sim_time_s``). The record is
converted to the core frame (``flmpc_ros.ros.frames``) as a ``simulation.Trace`` sampled at
the control rate (sim_node publishes once per control period in lockstep), the metrics
are ``metrics.compute_metrics`` and the table is ``reproduce.summary_table``, so the
numbers read like flmpc-reproduce's. Two fields mean something slightly different over
DDS: ``step_time_ms`` is the round trip state -> command as this process sees it (DDS and
the controller's step together), and ``solver_failures`` is the controller's count from
its last /diagnostics report.

Writes to --out (default ``out/closed_loop``): ``metrics.json`` (``{scenario:
{controller: metrics}}``, as flmpc-reproduce), ``<scenario>_<controller>.csv`` (the
trace, reproduce's columns), ``<scenario>_<controller>.npz`` (every array of the trace
at full precision), ``<scenario>.png``, ``run_info.json`` (mode, domain, counts,
diagnostics) and ``logs/<node>.log``; and, unless ``--no-bag``, ``bag/``: a rosbag2 bag
(MCAP, zstd chunks, each topic's offered QoS; see ``flmpc_ros.ros.bag``) of every topic
of the loop (true and measured state, state/attitude and state/rates, setpoints, torque,
attitude and rate targets, /diagnostics and, in lockstep, /clock), each message at its
header stamp (/clock at its value). The recorder's subscriptions are the bag's (one per
topic, so the start gates count the same readers), so the bag holds what the record
holds; its file list and one line per topic are printed after the table.

With ``--namespace /uav1`` every node of the loop runs in that namespace; in lockstep
/clock is remapped to ``<namespace>/clock`` too, so several loops can share a domain.
Every child runs in its own process group and is stopped (SIGINT, SIGTERM, SIGKILL)
when the run ends, however it ends; the children also get SIGTERM if this process dies.

Exit codes: 0 done; 1 the run failed (a node died, timeout, incomplete record);
2 bad input (unknown controller or scenario).
"""

import argparse
from dataclasses import dataclass
import json
import os
from pathlib import Path
import re
import signal
import sys
import time
from typing import Any

from flmpc_ros.core.config import load_controller_settings, TORQUE_CONTROLLER_NAMES
from flmpc_ros.ros import frames, processes, topics, wiring
from flmpc_ros.ros.bag import BagTap, BagWriter, declared_qos, summary_lines
from flmpc_ros.ros.messages import NS_PER_S, stamp_ns
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.reproduce import summary_table, write_csv
from flmpc_ros.sim.simulation import control_step_count, plant_steps_per_control_step, Trace
import numpy as np

PACKAGE = 'flmpc_ros'
NODES = ('reference', 'controller', 'sim_node')
READY_TIMEOUT_S = 30.0
INSTALL_WAIT_S = 10.0
STOP_TIMEOUT_S = 5.0
RECORDER_DEPTH = 10000     # messages the recorder can queue per topic
DRAIN_PASS_S = 0.05        # at the end, a pass that brings no message this long ends the record


class RunError(Exception):
    """The closed-loop run did not complete; the message says why."""


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='flmpc-closed-loop',
        description='Run sim_node, controller and reference as separate ROS 2 processes, '
                    'record the loop and print the metrics as flmpc-reproduce does.')
    parser.add_argument('--scenario', default='case2', metavar='NAME|FILE',
                        help='shipped scenario (case1, case2, case3) or a scenario file '
                             '(default: case2)')
    parser.add_argument('--controller', default='flmpc', choices=TORQUE_CONTROLLER_NAMES,
                        help='controller_type of the controller node (default: flmpc)')
    parser.add_argument('--domain-id', type=int, metavar='N',
                        help='ROS_DOMAIN_ID of every process (default: $ROS_DOMAIN_ID, else 0)')
    parser.add_argument('--namespace', default='', metavar='NS',
                        help='namespace of the loop, e.g. /uav1 (default: none)')
    parser.add_argument('--out', default='out/closed_loop', metavar='DIR',
                        help='output directory (default: out/closed_loop)')
    parser.add_argument('--realtime', action='store_true',
                        help='run against wall time instead of lockstep')
    parser.add_argument('--timeout', type=float, metavar='S',
                        help='wall-time limit of the run (default: 60 s + 20 x duration)')
    parser.add_argument('--no-bag', action='store_true',
                        help='do not record the loop into DIR/bag')
    return parser


def main(argv=None) -> int:
    """Run flmpc-closed-loop; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:       # --help (0) or a usage error (2)
        return int(done.code or 0)
    try:
        plan = prepare(args)
    except (ValueError, FileNotFoundError) as error:
        print(f'flmpc-closed-loop: error: {error}', file=sys.stderr)
        return 2
    try:
        record = run_loop(plan)
        trace = build_trace(plan, record)
    except RunError as error:
        print(f'flmpc-closed-loop: run failed: {error}', file=sys.stderr)
        return 1
    results = write_results(plan, trace, record)
    print(summary_table(results))
    if record.get('bag'):
        print('\n'.join(summary_lines(record['bag'])))
    return 0


# ----- inputs ---------------------------------------------------------------------------


@dataclass(frozen=True)
class RunPlan:
    """Everything one closed-loop run needs, checked (``prepare``)."""

    scenario: Any              # flmpc_ros.sim.scenario.Scenario
    scenario_path: Path
    settings: Any              # the controller's Settings
    controller: str
    domain_id: int
    namespace: str             # '' or '/a/b'
    out: Path
    lockstep: bool
    bag: bool                  # record the loop into out/bag
    timeout_s: float


def prepare(args) -> RunPlan:
    """Check every input and gather what the run needs; raise ValueError on bad input."""
    from flmpc_ros.sim.scenario import load_scenario, resolve_scenario
    path = resolve_scenario(args.scenario).resolve()
    scenario = load_scenario(path)
    settings = load_controller_settings(overrides={'controller_type': args.controller})
    plant_steps_per_control_step(scenario.plant_rate_hz, settings['ts'])
    domain_id = args.domain_id
    if domain_id is None:
        text = os.environ.get('ROS_DOMAIN_ID', '0').strip() or '0'
        if not text.isdigit():
            raise ValueError(f'ROS_DOMAIN_ID={text!r} is not a number; give --domain-id')
        domain_id = int(text)
    if not 0 <= domain_id <= 232:
        raise ValueError(f'--domain-id must be in 0..232, got {domain_id}')
    duration = scenario.duration_s
    return RunPlan(
        scenario=scenario, scenario_path=path, settings=settings,
        controller=args.controller, domain_id=domain_id,
        namespace=wiring.normalize_namespace(args.namespace), out=Path(args.out),
        lockstep=not args.realtime, bag=not args.no_bag,
        timeout_s=args.timeout if args.timeout else 60.0 + 20.0 * duration)


def package_paths():
    """Return (lib dir with the executables, share dir) of the installed package."""
    try:
        from ament_index_python.packages import get_package_prefix
        prefix = Path(get_package_prefix(PACKAGE))
    except Exception:  # noqa: BLE001 - not in the ament index: try this interpreter's
        prefix = Path(sys.prefix)
    lib, share = prefix / 'lib' / PACKAGE, prefix / 'share' / PACKAGE
    # scripts/env.sh re-creates lib/flmpc_ros on every run: give a concurrent one time.
    deadline = time.monotonic() + INSTALL_WAIT_S
    while not all(os.access(lib / exe, os.X_OK) for exe in NODES):
        if time.monotonic() > deadline:
            raise RunError(f'{lib} lacks one of {", ".join(NODES)} '
                           '(run `source scripts/env.sh`)')
        time.sleep(0.1)
    return lib, share


# ----- processes ------------------------------------------------------------------------


def _interrupt(signum, frame):
    raise KeyboardInterrupt(f'signal {signum}')


def node_specs(plan):
    """Return the loop's nodes: the launch file's, with this process as one more reader."""
    return wiring.closed_loop(scenario=str(plan.scenario_path), controller=plan.controller,
                              lockstep=plan.lockstep, namespace=plan.namespace,
                              recorder=True, stop_at_end=True)


def node_commands(plan, lib: Path, share: Path) -> dict:
    """Return each node's command line, as ros2 launch would build it (``wiring``)."""
    return wiring.command_lines(node_specs(plan), lib, plan.out / 'params', share / 'config')


def log_tail(path: Path, lines: int = 15) -> str:
    """Return the last lines of a node's log, indented, for an error message."""
    try:
        text = path.read_text(errors='replace').splitlines()[-lines:]
    except OSError:
        return '    (no log)'
    return '\n'.join('    ' + line for line in text)


# ----- recording ------------------------------------------------------------------------


class Recorder:
    """
    Subscriptions of one loop; every message is kept, keyed by its stamp (ns).

    The callbacks only copy numbers (the frame conversions run once, afterwards), so
    this process stays light beside the nodes it watches.
    """

    def __init__(self, node, lockstep: bool, controller_fqn: str, tap=None, clock_topic=None):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import QuaternionStamped, Vector3Stamped, WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Imu
        self.true_states, self.measured, self.setpoints, self.commands = {}, {}, {}, {}
        self.state_wall, self.command_wall = {}, {}
        self.diagnostics = {}
        self._controller_name = f'{controller_fqn}: '
        self._setpoint_type = Vector3Stamped

        def subscribe(msg_type, topic, callback, qos_topic=None):
            profile = _deep(topics.qos(qos_topic or topic, reliable_state=lockstep))
            if tap is None:
                return node.create_subscription(msg_type, topic, callback, profile)
            # one subscription per topic: the bag's raw one hands the message on
            return tap.subscribe(msg_type, topic, profile, callback,
                                 declared_qos(qos_topic or topic, reliable_state=lockstep))

        self._subscribe = subscribe
        self._tap = tap
        self._inputs = [subscribe(Imu, topics.TRUE_STATE_IMU, self._on_true),
                        subscribe(Imu, topics.STATE_IMU, self._on_measured),
                        subscribe(WrenchStamped, topics.TORQUE_COMMAND, self._on_command)]
        subscribe(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics)
        if tap is not None:     # the loop's other topics, for the bag alone
            for msg_type, topic in ((QuaternionStamped, topics.STATE_ATTITUDE),
                                    (Vector3Stamped, topics.STATE_RATES),
                                    (QuaternionStamped, topics.ATTITUDE_TARGET),
                                    (Vector3Stamped, topics.RATE_TARGET)):
                subscribe(msg_type, topic, None)
            if clock_topic:
                subscribe(Clock, clock_topic, None, qos_topic=topics.CLOCK)
        self.armed = False

    def arm(self, when_matched: bool = True) -> bool:
        """
        Subscribe to the setpoint once every other input is matched; return ``armed``.

        In lockstep the reference waits for this subscription (``wait_subscribers``) and
        sim_node for the first setpoint, so the loop cannot start before this recorder
        hears the simulator and the controller: no message of the run is missed.
        """
        if not self.armed and (not when_matched or all(
                sub.get_publisher_count() >= 1 for sub in self._inputs)):
            self._subscribe(self._setpoint_type, topics.SETPOINT_EULER, self._on_setpoint)
            self.armed = True
        return self.armed

    def received(self) -> int:
        """Return how many messages have arrived so far (the bag's count, if recording)."""
        if self._tap is not None:
            return sum(self._tap.bag.counts.values())
        return sum(map(len, (self.true_states, self.measured, self.setpoints, self.commands)))

    @staticmethod
    def _key(msg) -> int:
        return stamp_ns(msg.header.stamp)

    def _on_true(self, msg):
        # setdefault: a lockstep re-send repeats the same message; keep the first.
        self.true_states.setdefault(self._key(msg), _imu_numbers(msg))

    def _on_measured(self, msg):
        key = self._key(msg)
        if key not in self.measured:
            self.measured[key] = _imu_numbers(msg)
            self.state_wall[key] = time.monotonic()

    def _on_setpoint(self, msg):
        v = msg.vector
        self.setpoints.setdefault(self._key(msg), (v.x, v.y, v.z))

    def _on_command(self, msg):
        key = self._key(msg)
        if key not in self.commands:
            t = msg.wrench.torque
            self.commands[key] = (t.x, t.y, t.z)
            self.command_wall[key] = time.monotonic()

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.startswith(self._controller_name):
                self.diagnostics = {kv.key: kv.value for kv in status.values}


def _deep(profile):
    """
    Return ``profile`` with a queue deep enough for a whole run.

    Only the reader's own queue changes (depth does not take part in QoS matching), so
    a moment in which this process is not scheduled cannot cost it samples, while the
    nodes keep the QoS of ``topics``.
    """
    from rclpy.qos import QoSProfile
    return QoSProfile(history=profile.history, depth=RECORDER_DEPTH,
                      reliability=profile.reliability, durability=profile.durability)


def _imu_numbers(msg) -> tuple:
    o, w = msg.orientation, msg.angular_velocity
    return (o.x, o.y, o.z, o.w), (w.x, w.y, w.z)


def _core_state(numbers) -> np.ndarray:
    return frames.ros_imu_to_core_state(*numbers)


def run_loop(plan) -> dict:
    """Start the nodes, record until the scenario ends, stop them; return the record."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    lib, share = package_paths()
    commands = node_commands(plan, lib, share)
    logs = plan.out / 'logs'
    # rcl reads the discovery range from the environment when the context starts.
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=plan.domain_id)
    children = {}
    bag = None
    started = time.monotonic()
    # SIGTERM (and SIGHUP) would end this process without `finally`: make them unwind.
    previous = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        node = rclpy.create_node('closed_loop_recorder', namespace=plan.namespace or None,
                                 context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if plan.bag:
            bag = BagWriter(plan.out / 'bag', overwrite=True)
        # lockstep: sim_node's /clock (remapped into the namespace, see wiring.closed_loop)
        clock_topic = (f'{plan.namespace}{topics.CLOCK}' if plan.namespace
                       else topics.CLOCK) if plan.lockstep else None
        recorder = Recorder(node, plan.lockstep, f'{plan.namespace}/controller',
                            tap=BagTap(node, bag) if bag else None, clock_topic=clock_topic)
        loop = _Loop(plan, executor, recorder, children, logs)

        def start(name):
            children[name] = processes.start_process(commands[name], plan.domain_id,
                                                     logs / f'{name}.log')

        if plan.lockstep:
            # The start-up gates (see Recorder.arm) order everything: start all at once.
            for name in NODES:
                start(name)
        else:
            # Wall time runs from sim_node's start: start it once the others are up.
            recorder.arm(when_matched=False)
            start('reference')
            start('controller')
            loop.wait_until_ready(node)
            start('sim_node')
        loop.record()
    except (KeyboardInterrupt, ExternalShutdownException):
        raise RunError('interrupted') from None
    finally:
        codes = dict(zip(children, processes.stop_processes(children.values())))
        context.try_shutdown()
        if bag is not None:
            bag.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    _progress(f'{plan.scenario.name} / {plan.controller} done in '
              f'{time.monotonic() - started:.1f} s (exit codes {codes})')
    if codes.get('sim_node') not in (0, None):
        raise RunError(f'sim_node exited with {codes["sim_node"]}:\n'
                       f'{log_tail(logs / "sim_node.log")}')
    return {'recorder': recorder, 'exit_codes': codes,
            'wall_time_s': time.monotonic() - started,
            'bag': bag.path if bag else None, 'bag_counts': dict(bag.counts) if bag else {}}


class _Loop:
    """Spin the recorder while watching the children."""

    def __init__(self, plan, executor, recorder, children, logs):
        self.plan, self.executor = plan, executor
        self.recorder, self.processes, self.logs = recorder, children, logs
        ts = float(plan.settings['ts'])
        self.last_key = control_step_count(plan.scenario.duration_s, ts) * int(
            round(ts * NS_PER_S))
        self.started = time.monotonic()

    def spin_until(self, predicate, timeout: float, what: str):
        """Spin until ``predicate()``; RunError on timeout or when a node died."""
        deadline = time.monotonic() + timeout
        while not predicate():
            self._check_children()
            if time.monotonic() > deadline:
                raise RunError(f'timeout after {timeout:.0f} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.02)

    def _check_children(self):
        for name, proc in self.processes.items():
            code = proc.poll()
            if code is not None and not (name == 'sim_node' and code == 0):
                raise RunError(f'{name} exited early with {code}:\n'
                               f'{log_tail(self.logs / f"{name}.log")}')

    def wait_until_ready(self, node):
        """Wait until the reference and controller are in the graph (real-time mode)."""
        def ready():
            return (node.count_publishers(topics.SETPOINT_EULER) >= 1
                    and node.count_subscribers(topics.SETPOINT_EULER) >= 2
                    and node.count_publishers(topics.TORQUE_COMMAND) >= 1)

        self.spin_until(ready, READY_TIMEOUT_S, 'the reference and controller nodes')

    def record(self):
        """Spin until the last state of the scenario arrived (lockstep) or sim_node ended."""
        recorder, sim = self.recorder, self.processes['sim_node']
        self.spin_until(lambda: recorder.arm() and bool(recorder.true_states),
                        READY_TIMEOUT_S + self.plan.timeout_s, 'the first state')
        first = time.monotonic()
        _progress(f'first state after {first - self.started:.1f} s')
        if self.plan.lockstep:
            done = (lambda: self.last_key in recorder.true_states)
        else:
            done = (lambda: sim.poll() is not None)
        self.spin_until(done, self.plan.timeout_s, 'the end of the scenario')
        _progress(f'scenario ran in {time.monotonic() - first:.1f} s')
        # sim_node stops by itself at max_sim_time_s; meanwhile drain what is in flight.
        try:
            self.spin_until(lambda: sim.poll() is not None, STOP_TIMEOUT_S, 'sim_node')
        except RunError:
            pass   # the record is complete; stop_processes ends it
        self.drain()

    def drain(self):
        """
        Take what is still queued in this process's readers, until a pass brings nothing.

        sim_node exits once its last messages are acknowledged, which happens when they
        reach the reader's queue, not when a callback took them: without this, under load
        the bag could miss the final instant's messages.
        """
        deadline = time.monotonic() + STOP_TIMEOUT_S
        seen = -1
        while time.monotonic() < deadline and self.recorder.received() != seen:
            seen = self.recorder.received()
            self.executor.spin_once(timeout_sec=DRAIN_PASS_S)


def _progress(text: str):
    print(f'flmpc-closed-loop: {text}', file=sys.stderr, flush=True)


# ----- the trace ------------------------------------------------------------------------


def _unwrap_like(angles: np.ndarray, start: float) -> np.ndarray:
    """Unwrap an angle series and shift it by whole turns to start near ``start``."""
    unwrapped = np.unwrap(angles)
    turns = np.round((start - unwrapped[0]) / (2.0 * np.pi)) if unwrapped.size else 0.0
    return unwrapped + 2.0 * np.pi * turns


def _continuous_states(states: np.ndarray, x0) -> np.ndarray:
    states = np.array(states, dtype=float)
    for axis in (0, 2):     # frames returns phi, psi in (-pi, pi]; the core's are continuous
        states[:, axis] = _unwrap_like(states[:, axis], x0[axis])
    return states


def _held_torques(raw_commands) -> np.ndarray:
    """Convert FLU commands to FRD with sim_node's rule: a non-finite one keeps the last."""
    held, last = [], np.zeros(3)
    for raw in raw_commands:
        torque = frames.body_flu_to_frd(raw)
        if np.all(np.isfinite(torque)):
            last = torque
        held.append(last)
    return np.array(held, dtype=float).reshape(-1, 3)


def _or_nan(convert, raw, size: int) -> np.ndarray:
    try:
        return convert(raw)
    except ValueError:      # a measurement or setpoint frames refuses (non-finite)
        return np.full(size, np.nan)


def _seen_references(recorder, control_keys, planned: np.ndarray) -> np.ndarray:
    """Return the setpoints the controller was sent (core frame), yaw kept continuous."""
    seen = planned.copy()
    for i, key in enumerate(control_keys):
        if key in recorder.setpoints:
            euler = _or_nan(frames.ros_rpy_to_core_euler, recorder.setpoints[key], 3)
            seen[i] = planned[i] + _wrap(euler - planned[i])
    return seen


def _round_trips(recorder, control_keys) -> np.ndarray:
    """Return the wall time from each state to its command, as this process saw them."""
    trips = np.array([recorder.command_wall[k] - recorder.state_wall[k]
                      if k in recorder.state_wall and k in recorder.command_wall
                      else np.nan for k in control_keys])
    if np.any(np.isfinite(trips)):
        # A measurement this process missed counts as a typical step.
        trips[~np.isfinite(trips)] = np.nanmedian(trips)
    return trips


def _true_states(recorder, keys, x0) -> np.ndarray:
    try:
        states = [_core_state(recorder.true_states[k]) for k in keys]
    except ValueError as error:
        raise RunError(f'unreadable true state: {error}') from error
    return _continuous_states(states, x0)


def build_trace(plan, record) -> Trace:
    """Turn the record into a Trace at the control rate; RunError if it has gaps."""
    recorder = record['recorder']
    if plan.lockstep:
        keys, control_keys = _lockstep_keys(plan, recorder)
    else:
        keys, control_keys = _realtime_keys(recorder)
    scenario, ts = plan.scenario, float(plan.settings['ts'])
    t = (np.array(keys) - keys[0]) / NS_PER_S
    t_control = (np.array(control_keys) - keys[0]) / NS_PER_S
    commands = _held_torques([recorder.commands[k] for k in control_keys])
    measured = np.array([_or_nan(_core_state, recorder.measured[k], 6)
                         if k in recorder.measured else np.full(6, np.nan)
                         for k in control_keys]).reshape(-1, 6)
    n = len(control_keys)
    return Trace(
        scenario=scenario.name, controller=plan.controller, ts=ts, plant_rate_hz=1.0 / ts,
        t=t, reference=scenario.reference_at(t),
        state=_true_states(recorder, keys, scenario.initial_state),
        torque=_torque_at_samples(keys, control_keys, commands),
        disturbance=np.zeros((len(keys), 3)), t_control=t_control,
        reference_control=_seen_references(recorder, control_keys,
                                           scenario.reference_at(t_control)),
        measured=measured, torque_command=commands,
        step_time_s=_round_trips(recorder, control_keys), qp_time_s=np.zeros(n),
        iterations=np.zeros(n, dtype=int), status=np.array(['over DDS'] * n, dtype=object),
        fallback=np.zeros(n, dtype=bool), guard_active=np.zeros(n, dtype=bool),
        cost=np.zeros(n), failures=_diagnostic_int(recorder, 'solver_failures'))


def _wrap(angle):
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


def _lockstep_keys(plan, recorder):
    period = int(round(float(plan.settings['ts']) * NS_PER_S))
    steps = control_step_count(plan.scenario.duration_s, float(plan.settings['ts']))
    keys = [k * period for k in range(steps + 1)]
    missing_states = [k for k in keys if k not in recorder.true_states]
    missing_commands = [k for k in keys[:-1] if k not in recorder.commands]
    if missing_states or missing_commands:
        raise RunError(f'incomplete record: {len(missing_states)} of {len(keys)} states and '
                       f'{len(missing_commands)} of {steps} commands missing (first missing '
                       f'state t = {_first_s(missing_states)}, command t = '
                       f'{_first_s(missing_commands)})')
    return keys, keys[:-1]


def _first_s(keys):
    return f'{keys[0] / NS_PER_S:.3f} s' if keys else '-'


def _realtime_keys(recorder):
    keys = sorted(recorder.true_states)
    if len(keys) < 2:
        raise RunError(f'only {len(keys)} true states recorded')
    control_keys = sorted(k for k in recorder.commands if keys[0] <= k <= keys[-1])
    if not control_keys:
        raise RunError('no torque command recorded')
    return keys, control_keys


def _torque_at_samples(keys, control_keys, commands) -> np.ndarray:
    """Return the torque held at each state sample: the last command stamped <= it."""
    index = np.searchsorted(np.asarray(control_keys), np.asarray(keys), side='right') - 1
    torque = np.where(index[:, None] >= 0, commands[np.clip(index, 0, None)], 0.0)
    if len(keys) > 1:
        torque[-1] = torque[-2]   # as simulation.Trace: no step follows the last sample
    return torque


def _diagnostic_int(recorder, key: str) -> int:
    try:
        return int(recorder.diagnostics[key])
    except (KeyError, ValueError):
        return 0


# ----- outputs --------------------------------------------------------------------------


def write_results(plan, trace: Trace, record) -> dict:
    """Write metrics.json, CSV, NPZ, figure and run_info.json; return reproduce's results."""
    from flmpc_ros.sim.plotting import plot_scenario
    out, settings, scenario = plan.out, plan.settings, plan.scenario
    out.mkdir(parents=True, exist_ok=True)
    metrics = compute_metrics(trace, scenario, settings['torque_max'], settings['rate_max'])
    metrics['solver_failures'] = trace.failures
    name = f'{scenario.name}_{trace.controller}'
    results = {scenario.name: {trace.controller: {'trace': trace, 'metrics': metrics}}}
    (out / 'metrics.json').write_text(
        json.dumps({scenario.name: {trace.controller: metrics}}, indent=2) + '\n')
    write_csv(trace, out / f'{name}.csv')
    np.savez(out / f'{name}.npz', **{field: getattr(trace, field)
                                     for field in trace.array_fields() if field != 'status'})
    plot_scenario(scenario, {trace.controller: trace}, settings['torque_max'],
                  settings['rate_max'], out / f'{scenario.name}.png')
    (out / 'run_info.json').write_text(json.dumps(run_info(plan, trace, record), indent=2)
                                       + '\n')
    return results


def run_info(plan, trace: Trace, record) -> dict:
    """Describe how the run went: mode, domain, sample counts, the controller's report."""
    recorder = record['recorder']
    return {
        'mode': 'lockstep' if plan.lockstep else 'realtime',
        'scenario': plan.scenario.name, 'scenario_file': str(plan.scenario_path),
        'controller': plan.controller, 'domain_id': plan.domain_id,
        'namespace': plan.namespace or '/', 'wall_time_s': record['wall_time_s'],
        'samples': len(trace.t), 'control_steps': len(trace.t_control),
        'received': {'true_states': len(recorder.true_states),
                     'measurements': len(recorder.measured),
                     'setpoints': len(recorder.setpoints),
                     'commands': len(recorder.commands)},
        'exit_codes': record['exit_codes'],
        'bag_messages': record.get('bag_counts', {}),
        'sim_node_counters': sim_counters(plan.out / 'logs' / 'sim_node.log'),
        'controller_diagnostics': recorder.diagnostics,
    }


def sim_counters(log_path: Path) -> dict:
    """Read sim_node's closing line (bad commands, re-sends, ...) from its log."""
    try:
        lines = log_path.read_text(errors='replace').splitlines()
    except OSError:
        return {}
    for line in reversed(lines):
        if 'max_sim_time_s reached' in line:
            counts = re.findall(r'([a-z][a-z ]*?) (\d+)(?:,|$)', line.split('; ', 1)[-1])
            return {name.strip().replace(' ', '_'): int(value) for name, value in counts}
    return {}


if __name__ == '__main__':
    sys.exit(main())
