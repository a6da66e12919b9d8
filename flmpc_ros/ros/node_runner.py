"""How every node of the package starts, spins and stops."""

import gc
import time
import traceback

from flmpc_ros.ros.executor import ControlExecutor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

INVALID_PARAMETERS = 2
SPIN_PERIOD_S = 0.1  # how often the loop looks at its stop condition when idle
RESEND_S = 2.0  # a service request unanswered this long is sent again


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


def wants_help(argv) -> bool:
    """Return True if the non-ROS command-line arguments ask for help."""
    return any(arg in ('-h', '--help') for arg in remove_ros_args(args=list(argv))[1:])
