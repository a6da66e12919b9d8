"""
How every node of the package starts, spins and stops, and answers ``--help``.

``run_node_main`` is every node's ``main``: ``--help`` prints the node's description and
its parameters, rows of its schemas with defaults, units and ranges
(``params.parameter_help``), and exits 0 before ROS starts; an unknown option is refused
(exit 2); anything else runs the node (``run_node``).
"""

import argparse
from dataclasses import dataclass
import gc
import os
from pathlib import Path
import sys
import time
import traceback
from typing import Callable, Optional

from flmpc_ros.core.config import config_dir
from flmpc_ros.ros import topics
from flmpc_ros.ros.executor import ControlExecutor
from flmpc_ros.ros.params import parameter_help
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

INVALID_PARAMETERS = 2
SPIN_PERIOD_S = 0.1  # how often the loop looks at its stop condition when idle
RESEND_S = 2.0  # a service request unanswered this long is sent again
FASTDDS_PROFILE_VARIABLE = 'FLMPC_FASTDDS_PROFILE'  # a profile's path, or none
FASTDDS_PROFILE_FILE = 'fastdds_loopback_udp.xml'   # in config/
NO_CLOCK_WARNING_S = 5.0  # use_sim_time true and no /clock publisher this long: say so


@dataclass(frozen=True)
class NodeHelp:
    """What a node's ``--help`` says: what it does, an example, and its parameters."""

    description: str
    example: str  # the arguments after the executable's name
    parameters: Callable[[], list]  # () -> [(ParamSpec, default)], read only for --help


def strip_ros_args(args):
    """Drop the ``--ros-args ... [--]`` sections, which belong to rclpy."""
    kept, in_ros = [], False
    for arg in args:
        if arg == '--ros-args':
            in_ros = True
        elif in_ros and arg == '--':
            in_ros = False
        elif not in_ros:
            kept.append(arg)
    return kept


def parse_command_line(name: str, argv, node_help: NodeHelp):
    """Handle ``--help`` (exit 0) and refuse unknown options (exit 2) before ROS starts."""
    parser = argparse.ArgumentParser(
        prog=name, formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(f'{node_help.description}\n\nusage with ROS arguments:\n'
                     f'  {name} {node_help.example}'),
        epilog=parameter_help(node_help.parameters()))
    return parser.parse_args(strip_ros_args(argv[1:]))


def run_node_main(make_node, name: str, args, node_help: NodeHelp, spin=None) -> int:
    """
    Be a node's ``main``: ``--help`` or a bad option end here, else ``run_node``.

    ``args`` is a full argv (program name first), default ``sys.argv``.
    """
    argv = list(sys.argv if args is None else args)
    try:
        parse_command_line(name, argv, node_help)
    except SystemExit as done:  # --help (0) or a usage error (2)
        return int(done.code or 0)
    return run_node(make_node, name, argv, spin)


def run_node(make_node, name: str, argv, spin=None) -> int:
    """
    Initialise rclpy, build the node, spin it and shut down cleanly; return the exit code.

    Invalid parameters (ValueError or ParameterException while building) give exit code
    2 with the reason logged; Ctrl-C and SIGTERM are normal ways to stop (exit 0).
    ``spin`` replaces ``spin_node`` (e.g. to stop when the node says it is finished).
    """
    profile = use_fastdds_profile()
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = make_node()
        except (ValueError, ParameterException) as error:
            rclpy.logging.get_logger(name).fatal(f'invalid parameters: {error}')
            return INVALID_PARAMETERS
        if profile:
            node.get_logger().info(f'Fast DDS: UDPv4 on the loopback interface, no shared '
                                   f'memory ({profile}; docs/reliability.md)')
        settle_garbage_collector()
        (spin or spin_node)(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def spin_node(node, until=None):
    """
    Spin ``node`` on a ``ControlExecutor`` until shutdown (or ``until()`` is true).

    An exception out of one pass (a callback's, or rclpy's own: under load, rclpy 7.1's
    ``take_message`` now and then raises "Unable to convert call argument '0' to Python
    object", seen at shutdown as in ros/joint_state_publisher#117) is logged and the loop
    goes on, so the node never dies of one bad message; at shutdown it ends the loop.
    """
    executor = ControlExecutor()
    executor.add_node(node)
    failures = 0
    clock_check = _ClockCheck(node)
    try:
        while rclpy.ok() and not (until is not None and until()):
            clock_check()
            try:
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
            except (KeyboardInterrupt, ExternalShutdownException):
                raise
            except Exception as error:  # noqa: BLE001 - survive it, say so, count it
                if not rclpy.ok():
                    break
                failures += 1
                # the whole traceback once; after that one throttled line per second. Two
                # call sites: rclpy's logger raises if one site changes its throttle
                message = f'executor pass failed ({failures} so far), spinning on: '
                if failures == 1:
                    node.get_logger().error(message + traceback.format_exc())
                else:
                    node.get_logger().error(message + f'{type(error).__name__}: {error}',
                                            throttle_duration_sec=1.0)
    finally:
        executor.shutdown()
    return failures


class _ClockCheck:
    """Warn once when a node on sim time finds no /clock publisher after a while."""

    def __init__(self, node):
        self._node = node
        self._due = None
        try:
            if node.get_parameter('use_sim_time').value:
                self._due = time.monotonic() + NO_CLOCK_WARNING_S
        except Exception:  # noqa: BLE001 - a node without the parameter: nothing to check
            self._due = None

    def __call__(self):
        if self._due is None or time.monotonic() < self._due:
            return
        self._due = None
        clock = self._node.resolve_topic_name(topics.CLOCK)
        if self._node.count_publishers(clock) == 0:
            self._node.get_logger().warning(
                f'use_sim_time is true but nothing publishes {clock} after '
                f'{NO_CLOCK_WARNING_S:g} s: the node clock stands still, so nothing it '
                'times is published. Start a simulator that owns the clock (sim_node with '
                'lockstep: true) or set use_sim_time:=false')


def use_fastdds_profile(environ=None) -> Optional[str]:
    """
    Make this process load the package's Fast DDS profile; return its path, or None.

    Called before rclpy starts. Under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the
    package's rule) rmw_fastrtps gives the participant shared memory, whose port check
    on a departed peer can hold the node's publish for up to a second
    (docs/reliability.md). The profile (config/fastdds_loopback_udp.xml) keeps the
    participant on UDP over the loopback interface, as confined as LOCALHOST, and it
    takes effect only with the range left to the system default, so the range is
    switched for this process. Nothing changes when the user chose otherwise: another
    range, a profile of their own (FASTRTPS_ or FASTDDS_DEFAULT_PROFILES_FILE), another
    RMW, or ``FLMPC_FASTDDS_PROFILE=none``; ``FLMPC_FASTDDS_PROFILE=PATH`` loads PATH.
    """
    environ = os.environ if environ is None else environ
    choice = environ.get(FASTDDS_PROFILE_VARIABLE, '')
    localhost = environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST' or (
        'ROS_AUTOMATIC_DISCOVERY_RANGE' not in environ
        and environ.get('ROS_LOCALHOST_ONLY') == '1')
    if (choice == 'none' or not localhost
            or environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp'
            or environ.get('FASTRTPS_DEFAULT_PROFILES_FILE')
            or environ.get('FASTDDS_DEFAULT_PROFILES_FILE')):
        return None
    path = Path(choice) if choice else Path(config_dir()) / FASTDDS_PROFILE_FILE
    if not path.is_file():
        return None
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(path)
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SYSTEM_DEFAULT'
    environ.pop('ROS_LOCALHOST_ONLY', None)
    return str(path)


def call_until_answered(executor, send, timeout: float, resend_s: float = RESEND_S):
    """
    Send an idempotent service request until answered; return the response, or None.

    ``send()`` sends one and returns its future; it is called again every ``resend_s``
    until a response comes, and None is returned once ``timeout`` s have passed.

    A server can answer before it has discovered the client's response reader, and
    rmw_fastrtps then drops the response (ros2/rmw_fastrtps#842): the service looked
    ready, and the call would wait forever. A new request after discovery is answered.
    """
    deadline = time.monotonic() + timeout
    while True:
        future = send()
        resend_at = min(deadline, time.monotonic() + resend_s)
        while not future.done() and time.monotonic() < resend_at:
            executor.spin_once(timeout_sec=0.01)
        if future.done():
            return future.result()
        future.cancel()
        if time.monotonic() >= deadline:
            return None


def settle_garbage_collector():
    """
    Collect once and freeze what start-up built (modules, messages, the controller).

    A full collection otherwise walks those ~10^5 long-lived objects now and then, a
    pause of milliseconds in the middle of a control step.
    """
    gc.collect()
    gc.freeze()
