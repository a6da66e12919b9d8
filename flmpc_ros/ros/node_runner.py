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
import sys
import time
import traceback
from typing import Callable

from flmpc_ros.ros.executor import ControlExecutor
from flmpc_ros.ros.params import parameter_help
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException

INVALID_PARAMETERS = 2
SPIN_PERIOD_S = 0.1  # how often the loop looks at its stop condition when idle
RESEND_S = 2.0  # a service request unanswered this long is sent again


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
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = make_node()
        except (ValueError, ParameterException) as error:
            rclpy.logging.get_logger(name).fatal(f'invalid parameters: {error}')
            return INVALID_PARAMETERS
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
    try:
        while rclpy.ok() and not (until is not None and until()):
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
