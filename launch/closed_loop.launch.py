"""
Launch the simulated closed loop: sim_node, controller and reference.

Arguments (``ros2 launch flmpc_ros closed_loop.launch.py --show-args`` lists them):
``scenario`` (case2), ``controller`` (flmpc), ``lockstep`` (false: wall time; true:
sim_node owns /clock and steps once per torque command), ``namespace`` (none; in
lockstep /clock is remapped into it), ``controller_params`` (flmpc.yaml) and
``controller_fifo_priority`` (0; P > 0 raises the controller's loop thread to SCHED_FIFO
P, its middleware threads staying normal).

Example: ``ros2 launch flmpc_ros closed_loop.launch.py scenario:=case3 lockstep:=true``.
The nodes, their parameter files, overrides and remappings are
``flmpc_ros.ros.wiring.closed_loop``: ``flmpc-closed-loop`` starts the same nodes.
"""

from flmpc_ros.ros import wiring
from flmpc_ros.ros.launch_support import describe


def generate_launch_description():
    """Declare the arguments and the nodes of ``wiring.closed_loop``."""
    return describe(wiring.CLOSED_LOOP_ARGUMENTS, wiring.closed_loop_from_arguments)
