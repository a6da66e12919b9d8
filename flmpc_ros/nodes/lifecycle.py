"""How every node of the package starts, spins and stops."""

import gc

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.utilities import remove_ros_args

INVALID_PARAMETERS = 2


def run_node(make_node, name: str, argv, spin=None) -> int:
    """
    Initialise rclpy, build the node, spin it and shut down cleanly; return the exit code.

    Invalid parameters (ValueError or ParameterException while building) give exit code
    2 with the reason logged; Ctrl-C and SIGTERM are normal ways to stop (exit 0).
    ``spin`` replaces ``rclpy.spin`` (e.g. to stop when the node says it is finished).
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
        (spin or rclpy.spin)(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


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
