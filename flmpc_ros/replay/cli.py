"""
flmpc-replay: a controller over a recorded flight (PX4 ULog or rosbag2 bag), open loop.

Usage: ``flmpc-replay LOG [--controller NAME] [--config FILE] [--quadrotor FILE]
[--torque-max-nm X [Y Z]] [--state-topic TOPIC] [--closed-loop] [--out DIR] [--no-plots]``
(also ``python -m flmpc_ros.replay``).

Open loop (always): each recorded state, at its own timestamp, goes into the controller
(``--controller``, default flmpc) with the log's attitude setpoint held at that instant as
the reference (where the log has none, the measured attitude itself, so the controller
is asked to hold it); a torque comes out, and nothing of it reaches the vehicle. The
states are the attitude samples (``flmpc_ros.replay.logs``), thinned to at least
``STEP_SPACING`` control periods apart when the log is faster than the controller; the
body rates are interpolated to each attitude stamp.

The incremental MPCs integrate their own past input (z[k-1], v[k-1] or x[k-1], U[k-1]);
replayed against a vehicle that never received that input they wind up. So where the
log holds the torque really applied (PX4's ``vehicle_torque_setpoint`` times
``--torque-max-nm``, or a bag's ``command/torque``), each step is first seeded with it
(``seed``: the state as if the last applied torque had been held over one period);
without it, or for a controller without ``seed`` (the cascaded one), the controller's
memory is reset before every step. The report states which was used.

Reports (stdout, and ``report.txt``): the log's cleaning counts (dropouts, duplicate
timestamps, sign flips, non-finite samples), the torque next to PX4's (RMS difference
per axis), steps at the torque bound and with a predicted rate at its bound, solver
fallbacks and step times, and the one-step prediction error: the plant model
(``flmpc_ros.core.model``, ``--quadrotor``) integrated from each recorded state over the
interval to the next one with the applied torque held as logged, minus the next recorded
state, per axis (only with an applied torque: without it the model has no input).

``--closed-loop`` also flies the log's attitude setpoints as the reference of a simulated
run (the plant from the log's first state, ``flmpc_ros.sim.simulation``) and reports its
tracking error beside the logged vehicle's own.

Writes to --out (default ``out/replay/<log name>``): ``metrics.json`` (``{log: {controller:
metrics}}``; the reproduce schema's keys where they apply: ``max_abs_torque_nm``,
``max_abs_rate_rad_s``, ``solver_failures``, ``step_time_ms``, ``rms_error_rad``, plus the
replay's own), ``replay.csv``, ``replay.png``, ``prediction_error.png`` and with
``--closed-loop`` ``closed_loop.png`` and ``closed_loop.csv``.

Exit codes: 0 done; 2 bad input (unknown controller, unreadable log, no attitude).
"""

import argparse
from pathlib import Path
import sys

from flmpc_ros.core.config import CONTROLLER_NAMES, load_controller_settings, load_quadrotor_params
from flmpc_ros.replay.engine import replay_closed_loop, replay_open_loop, torque_scale
from flmpc_ros.replay.logs import load_log, LogError
from flmpc_ros.replay.report import report_lines, write_outputs

MEMORY_MODES = ('auto', 'seed', 'reset')


def build_parser() -> argparse.ArgumentParser:
    """Build the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='flmpc-replay',
        description='Run a controller open loop over a recorded flight (PX4 ULog or rosbag2 '
                    'bag) and compare it with what the vehicle did.')
    parser.add_argument('log', metavar='LOG', help='PX4 ULog (.ulg) or rosbag2 bag')
    parser.add_argument('--controller', default='flmpc', choices=CONTROLLER_NAMES,
                        help='controller to replay (default: flmpc)')
    parser.add_argument('--config', metavar='FILE',
                        help='controller parameter file (ROS 2 format), over config/flmpc.yaml')
    parser.add_argument('--quadrotor', metavar='FILE',
                        help='quadrotor parameter file, over config/quadrotor.yaml')
    parser.add_argument('--torque-max-nm', type=float, nargs='+', metavar='X',
                        help="the torque (N*m) that PX4's normalized torque setpoint 1 means, "
                             'one value or roll pitch yaw (default: torque_max of the '
                             'controller settings)')
    parser.add_argument('--state-topic', metavar='TOPIC',
                        help='bag: the sensor_msgs/Imu state topic (default: state/imu, '
                             'autopilot/imu or sim/true_imu)')
    parser.add_argument('--memory', choices=MEMORY_MODES, default='auto',
                        help='auto: seed each step with the applied torque where the log '
                             "has it, else reset; seed; reset: the controller's memory "
                             'before every step (default: auto)')
    parser.add_argument('--closed-loop', action='store_true',
                        help="also fly the log's attitude setpoints in simulation")
    parser.add_argument('--out', metavar='DIR', help='output directory '
                        '(default: out/replay/<log name>)')
    parser.add_argument('--no-plots', action='store_true', help='skip the PNG figures')
    return parser


def main(argv=None) -> int:
    """Run flmpc-replay; return the exit code."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:       # --help (0) or a usage error (2)
        return int(done.code or 0)
    try:
        settings = load_controller_settings(args.config,
                                            overrides={'controller_type': args.controller})
        quad = load_quadrotor_params(args.quadrotor)
        scale = torque_scale(args.torque_max_nm, settings['torque_max'])
        log = load_log(args.log, args.state_topic)
    except (LogError, ValueError, FileNotFoundError) as error:
        print(f'flmpc-replay: error: {error}', file=sys.stderr)
        return 2
    from flmpc_ros.core.controllers import make_controller
    controller = make_controller(args.controller, settings, quad)
    if args.memory == 'seed' and (log.torque is None or not hasattr(controller, 'seed')):
        print('flmpc-replay: error: --memory seed needs an applied torque in the log and an '
              f'MPC controller (log torque: {log.topics.get("torque", "none")})',
              file=sys.stderr)
        return 2
    result = replay_open_loop(log, controller, settings, quad, scale,
                              seed=args.memory != 'reset')
    closed = None
    if args.closed_loop:
        closed = replay_closed_loop(log, args.controller, settings, quad)
    out = Path(args.out) if args.out else Path('out/replay') / Path(args.log).stem
    out.mkdir(parents=True, exist_ok=True)
    lines = report_lines(log, args.controller, settings, result, closed, scale)
    write_outputs(out, log, args.controller, settings, result, closed, lines,
                  plots=not args.no_plots)
    print('\n'.join(lines))
    print(f'written to {out}/')
    return 0


if __name__ == '__main__':
    sys.exit(main())
