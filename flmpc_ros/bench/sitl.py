"""
flmpc-bench sitl: the socket matrix, flmpc_rate and flmpc through ROS 2 and MAVLink.

Each run starts, as separate processes on a private ROS domain (LOCALHOST only), the
``controller`` and the ``mavlink_bridge`` of ``wiring.sitl`` (per-node overrides with
``wiring.updated``) and the MAVLink autopilot peer
(``test/integration/support/autopilot_peer.py``) on 127.0.0.1. This process publishes
the setpoint on ``setpoint/euler`` (REP 103, converted by ``flmpc_ros.ros.frames``):

1. level, yaw 0 (NED) until the peer reports on its output that it is in the offboard
   mode (PX4: OFFBOARD once the stream has run for a second; ArduPilot: GUIDED_NOGPS) and
   flies the bridge's setpoints;
2. case 2's setpoint: roll -0.25, pitch -0.2, yaw 0.5 rad (NED), for 4 s;
3. a yaw step through +-pi: yaw 0.5 -> 0.5 + 2.9 rad (wrapped: -2.88), the short way
   round across pi, roll and pitch held, for 5 s.

Behind a px4_like loop each phase lasts as long as the in-process bench's run behind
that loop (``phase_seconds``: 8 s behind the 0.3 s yaw loop, 16 s behind the 0.6 s one);
``--quick`` flies 2.5 s and 3.5 s.

The peer records its vehicle state at 1 kHz; each phase is measured on it with
``flmpc_ros.bench.autopilot.measure`` (settling per axis by flmpc_ros.sim.metrics,
overshoot, max |omega| / omega_max, the final error, diverged). CPU is the user + system
time of the controller and of the bridge process over the flight, in % of one core.

Cells: rate loop {ideal, first order tau 10/30/60 ms, px4_pid, px4_like with the yaw
loop's 63 % time 0.1/0.3/0.6 s (``px4y0.3``: 30 ms motors)} x one-way latency
{0, 20, 50, 100 ms, +-10 ms jitter where > 0} x telemetry rate {25, 50, 100, 250 Hz} x
transport {udp: PX4, tcp: ArduPilot}; each with flmpc (controller_type flmpc, its
next-step targets) and flmpc_rate (rate_loop_tau_s set to the cell's tau; on px4_like
the model flmpc-identify fits to that loop, ``flmpc_ros.bench.autopilot.identified_model``;
the link's latency is the bridge's TIMESYNC measurement, which the controller node
adds to the state's age and predicts the command's delay over).
Both run loop_mode timer (a step every ts on the newest state), the bridge streams at
1 / ts, and the mask is ``--mask-mode`` (default rates: the rate targets alone, as the
in-process matrix sends them; with attitude_rates PX4 flies the attitude and ignores
the roll and pitch rates, so a next-step attitude crawls). It asserts nothing;
``--quick`` runs one short cell.

Usage: ``flmpc-bench sitl [--quick] [--rate-loops ...] [--latencies-ms ...]
[--telemetry ...] [--transports ...] [--controllers ...] [--mask-mode M] [--loss 0.05]
[--out DIR]``, from the repository root (or ``--peer PATH``).
"""

import argparse
from dataclasses import dataclass
import itertools
import json
import math
import os
from pathlib import Path
import socket
import sys
import tempfile
import time
from types import SimpleNamespace
from typing import Dict, List, Optional, Sequence

from flmpc_ros.core.config import config_dir, read_parameter_file
from flmpc_ros.ros import frames, processes, topics, wiring
import numpy as np

LOCALHOST = '127.0.0.1'
RATE_LOOPS = {'ideal': ('ideal', 0.0), 'tau10': ('first_order', 0.01),
              'tau30': ('first_order', 0.03), 'tau60': ('first_order', 0.06),
              'px4_pid': ('px4_pid', 0.0), 'px4y0.1': ('px4_like', 0.1),
              'px4y0.3': ('px4_like', 0.3), 'px4y0.6': ('px4_like', 0.6)}
PX4_LIKE_MOTOR_S = 0.03
LATENCIES_MS = (0.0, 20.0, 50.0, 100.0)
JITTER_MS = 10.0
TELEMETRY_HZ = (25.0, 50.0, 100.0, 250.0)
TRANSPORTS = {'udp': 'px4', 'tcp': 'ardupilot'}
CONTROLLERS = ('flmpc', 'flmpc_rate')
MASK_MODES = ('rates', 'attitude_rates', 'attitude')
LEVEL = (0.0, 0.0, 0.0)
CASE2_SETPOINT = (-0.25, -0.2, 0.5)      # NED roll, pitch, yaw (rad)
YAW_STEP_RAD = 2.9                        # 0.5 -> 3.4 = -2.88 (wrapped), across +-pi
STEP_S, YAW_STEP_S = 4.0, 5.0
QUICK_STEP_S, QUICK_YAW_STEP_S = 2.5, 3.5
ENGAGE_TIMEOUT_S = 30.0
START_TIMEOUT_S = 120.0          # a cold numba cache compiles the controller's kernels
SETPOINT_PERIOD_S = 0.05
OFFBOARD_MODES = ('OFFBOARD', 'GUIDED', 'GUIDED_NOGPS')
PEER_RELATIVE = Path('test') / 'integration' / 'support' / 'autopilot_peer.py'


@dataclass(frozen=True)
class Cell:
    """One cell of the socket matrix."""

    rate_loop: str        # a RATE_LOOPS key
    latency_ms: float
    telemetry_hz: float
    transport: str        # udp (PX4) or tcp (ArduPilot)

    @property
    def label(self) -> str:
        return (f'{self.rate_loop:7s} {self.latency_ms:3.0f} ms {self.telemetry_hz:3.0f} Hz '
                f'{self.transport}')


def find_peer(path: Optional[str] = None) -> Path:
    """Return the autopilot peer script: ``path``, or the repository's, from here or cwd."""
    candidates = [Path(path)] if path else [
        Path.cwd() / PEER_RELATIVE, Path(__file__).resolve().parents[2] / PEER_RELATIVE]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f'autopilot peer not found (tried {", ".join(map(str, candidates))}); '
                            'run from the repository root or pass --peer')


def free_port(kind=socket.SOCK_DGRAM) -> int:
    """Return a port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((LOCALHOST, 0))
        return probe.getsockname()[1]


def wrapped_yaw_step(setpoint: Sequence[float], step: float = YAW_STEP_RAD) -> tuple:
    """Return ``setpoint`` with its yaw moved by ``step`` and wrapped to (-pi, pi]."""
    yaw = setpoint[2] + step
    return (setpoint[0], setpoint[1], math.pi - (math.pi - yaw) % (2.0 * math.pi))


def controller_ts() -> float:
    return float(read_parameter_file(config_dir() / 'flmpc.yaml')['ts'])


def node_specs(controller: str, cell: Cell, connection: str, mask_mode: str,
               loop_mode: str = 'timer', controller_params: str = ''):
    """
    Return the sitl wiring of one run, with the cell's per-node overrides.

    ``controller_params``: the controller's file as sitl.launch.py takes it; given, its
    rate-loop model is flown as it is (no model from the cell).
    """
    autopilot = TRANSPORTS[cell.transport]
    ts = controller_ts()
    specs = wiring.sitl(autopilot=autopilot, connection=connection, mask_mode=mask_mode,
                        loop_mode=loop_mode, controller=controller,
                        controller_params=controller_params or 'flmpc.yaml')
    controller_overrides = {'state_timeout_s': 0.5}
    if controller == 'flmpc_rate' and not controller_params:
        loop, tau = RATE_LOOPS[cell.rate_loop]
        defaults = read_parameter_file(config_dir() / 'flmpc.yaml')
        # the rate loop's tau as identified for the autopilot (docs/autopilot_controller.md);
        # px4_pid has no single tau: the shipped default stands for it. The link's latency
        # is the bridge's measurement (autopilot/link_latency), which the node passes on.
        if loop == 'px4_like':
            from flmpc_ros.bench.autopilot import Cell as MatrixCell, identified_settings
            from flmpc_ros.core.config import load_controller_settings
            base = load_controller_settings().replace(
                rate_margin=list(wiring.AUTOPILOT_RATE_MARGIN))
            fitted = identified_settings(MatrixCell('px4_like', 0.0, 0.0, 50.0, 'case2', tau,
                                                    PX4_LIKE_MOTOR_S), base)
            controller_overrides.update({key: [float(v) for v in fitted[key]] for key in (
                'rate_loop_tau_s', 'rate_loop_tau2_s', 'rate_loop_delay_s', 'rate_margin')})
            controller_overrides['rate_loop_uncertainty'] = fitted['rate_loop_uncertainty']
        else:
            controller_overrides['rate_loop_tau_s'] = \
                [tau] * 3 if loop != 'px4_pid' else list(defaults['rate_loop_tau_s'])
    return wiring.updated(specs, {
        'controller': controller_overrides,
        # TCP: the bridge starts before each peer listens, so keep its reconnect backoff short
        'mavlink_bridge': {'telemetry_rate_hz': float(cell.telemetry_hz), 'rate_hz': 1.0 / ts,
                           'heartbeat_timeout': 3.0, 'reconnect_min': 0.2,
                           'reconnect_max': 1.0}})


def peer_command(peer: Path, cell: Cell, port: int, record: Path, seed: int = 0,
                 loss: float = 0.0) -> List[str]:
    """Return the command line of the autopilot peer of ``cell``."""
    loop, tau = RATE_LOOPS[cell.rate_loop]
    jitter = JITTER_MS if cell.latency_ms > 0.0 else 0.0
    px4_like = ['--yaw-time-s', str(tau), '--motor-ms', str(1e3 * PX4_LIKE_MOTOR_S)] \
        if loop == 'px4_like' else []
    tau_ms = 1e3 * tau if tau and loop == 'first_order' else 30.0
    return [sys.executable, str(peer), '--autopilot', TRANSPORTS[cell.transport],
            '--transport', cell.transport, '--port', str(port), '--rate-loop', loop,
            '--tau-ms', str(tau_ms), *px4_like, '--telemetry-hz',
            str(cell.telemetry_hz), '--latency-ms', str(cell.latency_ms), '--jitter-ms',
            str(jitter), '--loss', str(loss), '--seed', str(seed), '--record', str(record)]


class SetpointProbe:
    """This process's ROS node: publishes setpoint/euler, reads the bridge's diagnostics."""

    def __init__(self, domain_id: int):
        os.environ.update(processes.ros_environment(domain_id))  # LOCALHOST, this domain
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor
        self._rclpy = rclpy
        self._vector = Vector3Stamped
        from rclpy.signals import SignalHandlerOptions
        self.context = rclpy.Context()
        # Ctrl-C stops the bench (rclpy's handler would only shut this context down)
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('sitl_bench', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.publisher = self.node.create_publisher(
            Vector3Stamped, topics.SETPOINT_EULER, topics.qos(topics.SETPOINT_EULER))
        self.bridge: Dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics,
                                      topics.qos(topics.DIAGNOSTICS))
        self.setpoint_ned = LEVEL
        self.node.create_timer(SETPOINT_PERIOD_S, self.publish)

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith('mavlink_bridge'):
                self.bridge = {kv.key: kv.value for kv in status.values}

    def publish(self) -> None:
        msg = self._vector()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.vector.x, msg.vector.y, msg.vector.z = (
            float(v) for v in frames.core_euler_to_ros_rpy(self.setpoint_ned))
        self.publisher.publish(msg)

    def step_to(self, setpoint_ned: Sequence[float]) -> float:
        """Publish a new setpoint now; return the monotonic time of the step."""
        self.setpoint_ned = tuple(float(v) for v in setpoint_ned)
        self.publish()
        return time.monotonic()

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def wait_for_controller(self, timeout: float) -> bool:
        return self.spin_until(lambda: self.publisher.get_subscription_count() > 0, timeout)

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)


class SitlSession:
    """The controller and bridge processes of one set-up, and the peers flown against them."""

    def __init__(self, controller: str, cell: Cell, domain_id: int, peer: Path,
                 workdir: Optional[Path] = None, mask_mode: str = 'rates',
                 loop_mode: str = 'timer', controller_params: str = ''):
        self.cell, self.controller, self.peer_path = cell, controller, peer
        self.domain_id = domain_id
        self.workdir = Path(workdir or tempfile.mkdtemp(prefix='flmpc-bench-sitl-'))
        kind = socket.SOCK_DGRAM if cell.transport == 'udp' else socket.SOCK_STREAM
        self.port = free_port(kind)
        prefix = 'udpin' if cell.transport == 'udp' else 'tcp'
        specs = node_specs(controller, cell, f'{prefix}:{LOCALHOST}:{self.port}',
                           mask_mode, loop_mode, controller_params)
        commands = wiring.command_lines(specs, processes.installed_executable('controller').parent,
                                        self.workdir / 'params')
        self.nodes = {name: processes.start_process(command, domain_id,
                                                    self.workdir / f'{name}.log')
                      for name, command in commands.items()}
        self.probe = SetpointProbe(domain_id)
        self.flights = 0

    def logs(self) -> str:
        return '\n'.join(f'--- {name}\n{processes.read_log(proc)[-3000:]}'
                         for name, proc in self.nodes.items())

    def fly(self, phases: Sequence[tuple], seed: int = 0, loss: float = 0.0,
            engage_timeout: float = ENGAGE_TIMEOUT_S) -> dict:
        """
        Fly one peer process through ``phases`` ((setpoint NED, seconds), ...).

        Returns the phases with their step times and the recording:
        ``{'phases': [(t_step, setpoint, seconds)], 't': ..., 'state': ..., 'peer': summary,
        'cpu': {node: % of one core}, 'bridge': its last /diagnostics values}``.
        """
        self.flights += 1
        record = self.workdir / f'flight{self.flights}.npz'
        self.probe.setpoint_ned = LEVEL
        self.probe.bridge = {}
        if not self.probe.wait_for_controller(START_TIMEOUT_S):
            raise RuntimeError(f'the controller never subscribed to the setpoint\n{self.logs()}')
        peer = processes.start_process(
            peer_command(self.peer_path, self.cell, self.port, record, seed, loss),
            self.domain_id, self.workdir / f'peer{self.flights}.log')
        try:
            # the peer's own word: the bridge may still show the last peer's mode; the
            # first flight also waits for the nodes' start
            timeout = engage_timeout if self.flights > 1 else START_TIMEOUT_S
            if not self.probe.spin_until(lambda: _peer_flying(peer), timeout):
                raise RuntimeError(f'the peer never went offboard\n{self.logs()}\n--- peer\n'
                                   f'{processes.read_log(peer)[-3000:]}')
            cpu_start = {name: processes.cpu_seconds(p.pid) for name, p in self.nodes.items()}
            wall_start = time.monotonic()
            stepped = []
            for setpoint, seconds in phases:
                stepped.append((self.probe.step_to(setpoint), tuple(setpoint), seconds))
                self.probe.spin_for(seconds)
            wall = time.monotonic() - wall_start
            cpu = {name: 100.0 * (processes.cpu_seconds(p.pid) - cpu_start[name]) / wall
                   for name, p in self.nodes.items()}
        finally:
            processes.stop_processes([peer])
        self.probe.setpoint_ned = LEVEL
        data = np.load(record)
        summary_path = record.with_suffix('.json')
        summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
        return {'phases': stepped, 't': data['t'], 'state': data['state'], 'peer': summary,
                'cpu': cpu, 'bridge': dict(self.probe.bridge)}

    def close(self) -> None:
        try:
            self.probe.close()
        finally:
            processes.stop_processes(self.nodes.values())


def _peer_flying(peer) -> bool:
    """Say whether the peer is in its offboard mode and flies the bridge's setpoints."""
    events = [line.split()[1:] for line in processes.read_log(peer).splitlines()
              if line.startswith(('autopilot_peer mode ', 'autopilot_peer flying'))]
    modes = [i for i, event in enumerate(events) if event[0] == 'mode']
    if not modes or events[modes[-1]][-1] not in OFFBOARD_MODES:
        return False
    return any(event == ['flying'] for event in events[modes[-1] + 1:])


def measure_phase(flight: dict, index: int, rate_max) -> dict:
    """
    Measure phase ``index`` of a flight on the peer's recording.

    The step of each axis is its reference change, from the previous phase's setpoint
    (level before the first) to this one's: an axis whose reference holds has no step.
    """
    from flmpc_ros.bench.autopilot import measure
    t_step, setpoint, seconds = flight['phases'][index]
    previous = flight['phases'][index - 1][1] if index else LEVEL
    t, state = flight['t'], flight['state']
    inside = (t >= t_step) & (t <= t_step + seconds)
    if np.count_nonzero(inside) < 2:
        raise RuntimeError(f'the peer recorded nothing in phase {index}')
    result = SimpleNamespace(t=t[inside] - t_step, state=state[inside])
    return measure(result, np.asarray(previous), np.asarray(setpoint), np.asarray(rate_max))


def phase_seconds(cell: Cell, quick: bool = False) -> tuple:
    """
    Return the case-2 and yaw-step phases' lengths (s) for ``cell``.

    Behind a px4_like loop each phase is as long as the in-process bench's run behind the
    same loop (``run_seconds``): its yaw loop is ten times slower than the others', and the
    yaw turn through pi is most of a run's time there.
    """
    if quick:
        return QUICK_STEP_S, QUICK_YAW_STEP_S
    from flmpc_ros.bench.autopilot import run_seconds
    loop, yaw_time_s = RATE_LOOPS[cell.rate_loop]
    return run_seconds(loop, yaw_time_s, STEP_S), run_seconds(loop, yaw_time_s, YAW_STEP_S)


def run_cell(cell: Cell, controller: str, domain_id: int, peer: Path, quick: bool = False,
             rate_max=1.5, mask_mode: str = 'rates', loss: float = 0.0,
             controller_params: str = '', phases_s=None) -> dict:
    """
    Run one (cell, controller): both phases on one flight; return their figures.

    ``phases_s``: (case 2, yaw step) lengths in s instead of ``phase_seconds``.
    """
    step_s, yaw_s = phases_s or phase_seconds(cell, quick)
    session = SitlSession(controller, cell, domain_id, peer, mask_mode=mask_mode,
                          controller_params=controller_params)
    try:
        flight = session.fly([(CASE2_SETPOINT, step_s),
                              (wrapped_yaw_step(CASE2_SETPOINT), yaw_s)], loss=loss)
    finally:
        session.close()
    return {'case2': measure_phase(flight, 0, rate_max),
            'yaw_step': measure_phase(flight, 1, rate_max),
            'cpu_percent': flight['cpu'], 'peer': flight['peer'],
            'link_latency_s': _number(flight['bridge'].get('link_latency_s')),
            'link_latency_source': flight['bridge'].get('link_latency_source')}


def _number(text) -> Optional[float]:
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def cells(rate_loops, latencies_ms, telemetry_hz, transports) -> List[Cell]:
    return [Cell(*values) for values in itertools.product(rate_loops, latencies_ms,
                                                          telemetry_hz, transports)]


def _phase_text(row: dict) -> str:
    settling = '/'.join('  -  ' if row['settling_s'][a] is None else f"{row['settling_s'][a]:5.2f}"
                        for a in ('roll', 'pitch', 'yaw'))
    overshoot = max((v or 0.0) for v in row['overshoot_pct'].values())
    state = 'DIVERGED' if row['diverged'] else ('ok' if row['converged'] else 'off')
    crossings = '/'.join(str(row['crossings'][a]) for a in ('roll', 'pitch', 'yaw'))
    return (f"{settling} {overshoot:5.1f}% {row['max_rate_ratio']:4.2f} "
            f"{row['final_error_rad']:6.3f} {crossings:8s} {state:8s}")


def format_row(cell: Cell, controller: str, figures: dict) -> str:
    """Return one line of the table."""
    if 'error' in figures:
        return f'{cell.label} {controller:10s} | ERROR {figures["error"]}'
    cpu = figures['cpu_percent']
    latency = figures.get('link_latency_s')
    return (f"{cell.label} {controller:10s} | {_phase_text(figures['case2'])} | "
            f"{_phase_text(figures['yaw_step'])} | {cpu.get('controller', 0.0):5.1f} "
            f"{cpu.get('mavlink_bridge', 0.0):5.1f} | "
            f"{'-' if latency is None else f'{1e3 * latency:5.1f}'}")


HEADER = ('rate    latency tel transport controller | case 2: settling r/p/y s, overshoot, '
          'max|w|/wmax, final rad, crossings r/p/y, state | yaw step through pi: the same | '
          'cpu % ctrl bridge '
          '| measured one-way latency ms')


def build_parser():
    """Build the command-line parser of ``flmpc-bench sitl``."""
    parser = argparse.ArgumentParser(prog='flmpc-bench sitl', description=__doc__.split('\n')[1])
    parser.add_argument('--quick', action='store_true',
                        help='one short cell (tau30, 50 ms, 50 Hz, udp), both controllers')
    parser.add_argument('--rate-loops', nargs='+', default=list(RATE_LOOPS),
                        choices=list(RATE_LOOPS))
    parser.add_argument('--latencies-ms', type=float, nargs='+', default=list(LATENCIES_MS))
    parser.add_argument('--telemetry', type=float, nargs='+', default=list(TELEMETRY_HZ),
                        help='telemetry rates in Hz (the bridge requests them)')
    parser.add_argument('--transports', nargs='+', default=list(TRANSPORTS),
                        choices=list(TRANSPORTS))
    parser.add_argument('--controllers', nargs='+', default=list(CONTROLLERS),
                        choices=list(CONTROLLERS))
    parser.add_argument('--mask-mode', choices=MASK_MODES, default='rates',
                        help="the bridge's SET_ATTITUDE_TARGET fields (default: rates)")
    parser.add_argument('--loss', type=float, default=0.0,
                        help="the peer's packet loss, both directions (e.g. 0.05)")
    parser.add_argument('--controller-params', default='',
                        help="the controller's parameter file (a config/ name or a path), "
                             'its rate-loop model flown as it is; default: flmpc.yaml and, '
                             "behind a PX4-like loop, flmpc-identify's fit of it")
    parser.add_argument('--phases-s', type=float, nargs=2, default=None,
                        metavar=('CASE2', 'YAW_STEP'),
                        help="the phases' lengths, s (default: as long as the in-process "
                             "bench's runs behind the same loop)")
    parser.add_argument('--domain-id', type=int, default=89)
    parser.add_argument('--peer', default=None, help='path of autopilot_peer.py')
    parser.add_argument('--out', default='out/bench', help='where bench_sitl.json goes')
    return parser


def main(argv=None) -> int:
    """Run the matrix, print the table and write bench_sitl.json."""
    args = build_parser().parse_args(argv)
    peer = find_peer(args.peer)
    selected = [Cell('tau30', 50.0, 50.0, 'udp')] if args.quick else cells(
        args.rate_loops, args.latencies_ms, args.telemetry, args.transports)
    rate_max = np.asarray(read_parameter_file(config_dir() / 'flmpc.yaml')['rate_max'], float)
    print(HEADER, flush=True)
    rows = []
    for cell in selected:
        for controller in args.controllers:
            try:
                figures = run_cell(cell, controller, args.domain_id, peer, args.quick, rate_max,
                                   args.mask_mode, args.loss, args.controller_params,
                                   args.phases_s)
            except (RuntimeError, OSError, ValueError) as error:
                figures = {'error': str(error).splitlines()[0]}
            print(format_row(cell, controller, figures), flush=True)
            rows.append({'cell': cell.__dict__, 'controller': controller,
                         'mask_mode': args.mask_mode, 'loss': args.loss,
                         'controller_params': args.controller_params or 'flmpc.yaml',
                         **figures})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench_sitl.json').write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
