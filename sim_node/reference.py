"""
reference: publish a scenario's attitude reference as a REP 103 setpoint.

The node evaluates ``Scenario.reference_at(t)`` (core Z-Y-X Euler, NED/FRD), converts it
with ``frames.core_euler_to_ros_rpy`` and publishes it as a Vector3Stamped (x = roll,
y = pitch, z = yaw, ENU/FLU) on ``topics.SETPOINT_EULER``.

Two time bases:

- wall / ROS time (``use_sim_time`` false): a timer at ``rate_hz``; t is measured on the
  node clock from the first tick, and the message is stamped with the node clock.
- sim time (``use_sim_time`` true): the node publishes once for EVERY /clock message
  (repeats included, so a late subscriber still gets the current setpoint when the
  simulator re-sends its clock) and nothing else. t is the clock value itself, i.e. the
  simulator's time since its start or its last reset, and the message is stamped with it.

Lockstep: sim_node (``lockstep_wait_setpoint``) sends the state of t only once the
setpoint stamped t has reached it, so every setpoint leaves before the state it belongs
to; as nothing else depends on wall time, runs repeat bit for bit. (One condition lies
with the controller: when setpoint and state wait in its executor together, rclpy serves
subscriptions in creation order, so it must subscribe to the setpoint first.)

Parameters: ``scenario`` (a shipped name such as ``case2`` or a path to a scenario file),
``rate_hz`` (timer rate in wall-time mode), ``wait_subscribers`` (publish nothing until
the setpoint topic has that many matched subscribers). All three change at run time
(``params.RuntimeParameters``): a new scenario is loaded and followed from the time
reached, a new rate restarts the timer; a scenario that does not load is refused. On sim time with
``wait_subscribers`` > 0 the node first sends one priming setpoint and answers no /clock
until every reader has acknowledged it (see ``ReferenceNode._primed``); sim_node repeats
its clock meanwhile. That keeps the first setpoint of a run from reaching the simulator
before the controller.
"""

import sys

from builtin_interfaces.msg import Time
from flmpc_ros.core.config import load_node_defaults, ParamSpec, Settings
from flmpc_ros.ros import frames, topics
from flmpc_ros.ros.messages import set_xyz, stamp_header, stamp_s
from flmpc_ros.ros.node_runner import NodeHelp, run_node_main
from flmpc_ros.ros.params import declare_schema, RuntimeParameters
from flmpc_ros.sim.scenario import load_scenario, resolve_scenario
from geometry_msgs.msg import Vector3Stamped
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

PRIMING_STAMP = Time(sec=0, nanosec=1)   # a stamp that is no simulator's step time
REFERENCE_SCHEMA = (
    ParamSpec('scenario', 'str', '-',
              'shipped scenario name (case1, case2, case3) or a path to a scenario file'),
    ParamSpec('rate_hz', 'float', 'Hz', 'publish rate when not on sim time', 0.1, 1e4),
    ParamSpec('wait_subscribers', 'int', '-',
              'publish only while the setpoint topic has at least this many matched '
              'subscribers (lockstep start-up: controller, simulator, recorders)', 0, 100),
)
PARAMETER_SCHEMA = REFERENCE_SCHEMA
LIVE_PARAMETERS = ('scenario', 'rate_hz', 'wait_subscribers')  # the others: start-up only
REFERENCE_DEFAULTS = load_node_defaults('reference.yaml', '/**/reference',
                                        REFERENCE_SCHEMA)


def setpoint_message(scenario, t: float, stamp) -> Vector3Stamped:
    """Build the REP 103 roll/pitch/yaw setpoint of ``scenario`` at time t (s)."""
    roll, pitch, yaw = frames.core_euler_to_ros_rpy(scenario.reference_at(t))
    msg = stamp_header(Vector3Stamped(), stamp, topics.WORLD_FRAME_ID)
    set_xyz(msg.vector, (roll, pitch, yaw))
    return msg


class ReferenceNode(Node):
    """Publish the scenario reference on the setpoint topic."""

    def __init__(self, **kwargs):
        super().__init__('reference', **kwargs)
        try:
            values = declare_schema(self, REFERENCE_SCHEMA, REFERENCE_DEFAULTS,
                                    live=LIVE_PARAMETERS)
        except ParameterException as error:
            raise ValueError(f'{error} (write rate_hz as a double, e.g. 100.0)') from error
        settings = Settings(REFERENCE_SCHEMA, values)
        name, rate_hz = settings['scenario'], settings['rate_hz']
        self._wait_subscribers = settings['wait_subscribers']
        self.scenario = load_scenario(resolve_scenario(name))
        self._runtime_parameters = RuntimeParameters(
            self, REFERENCE_SCHEMA, settings, LIVE_PARAMETERS, apply=self._apply,
            prepare=self._prepare)
        self._timer = None
        self._publisher = self.create_publisher(
            Vector3Stamped, topics.SETPOINT_EULER, topics.qos(topics.SETPOINT_EULER))
        self._start = None
        self._priming_state = 'idle'
        if self.get_parameter('use_sim_time').value:
            # Driven by the simulator's clock only: one setpoint per /clock message.
            self.create_subscription(Clock, topics.CLOCK, self._on_clock,
                                     topics.qos(topics.CLOCK))
            mode = 'on every /clock message (sim time)'
        else:
            self._timer = self.create_timer(1.0 / rate_hz, self._on_timer)
            mode = f'at {rate_hz:g} Hz (node clock)'
        self.get_logger().info(f'publishing the {self.scenario.name} reference on '
                               f'{self._publisher.topic_name} {mode}')

    @staticmethod
    def _prepare(settings, changed):
        """Load a new scenario before the change is taken (ValueError refuses it)."""
        if 'scenario' in changed:
            return load_scenario(resolve_scenario(settings['scenario']))
        return None

    def _apply(self, old, new, changed, scenario):
        self._wait_subscribers = new['wait_subscribers']
        if scenario is not None:
            self.scenario = scenario  # followed from the time reached
        if 'rate_hz' in changed and self._timer is not None:
            self._timer.timer_period_ns = round(1e9 / new['rate_hz'])

    def _matched(self) -> bool:
        return self._publisher.get_subscription_count() >= self._wait_subscribers

    def _primed(self, t: float) -> bool:
        """
        Return True once every reader has acknowledged one setpoint (sim time only).

        A writer can see a reader matched before that reader has matched the writer
        (discovery runs per pair of processes), and such a reader drops what it gets.
        An acknowledgement proves the match both ways, so the priming setpoint (the
        reference at t, stamped ``PRIMING_STAMP``, which no simulator waits for) makes
        sure the controller holds the right setpoint before the first state exists.
        """
        if self._priming_state == 'done' or self._wait_subscribers == 0:
            return True
        if not self._matched():
            return False
        if self._priming_state == 'idle':
            self._publisher.publish(setpoint_message(self.scenario, t, PRIMING_STAMP))
            self._priming_state = 'sent'
        if self._publisher.wait_for_all_acked(Duration(seconds=0)):
            self._priming_state = 'done'
        return False

    def _on_clock(self, msg: Clock):
        t = stamp_s(msg.clock)
        # Until primed, no answer: a lockstep simulator repeats its clock until one comes.
        if self._primed(t):
            self._publisher.publish(setpoint_message(self.scenario, t, msg.clock))

    def _on_timer(self):
        if not self._matched():
            return
        now = self.get_clock().now()
        if self._start is None:
            self._start = now
        t = (now - self._start).nanoseconds * 1e-9
        self._publisher.publish(setpoint_message(self.scenario, t, now.to_msg()))


def main(args=None) -> int:
    """Run the reference node; return the exit code."""
    return run_node_main(ReferenceNode, 'reference', args, NODE_HELP)


NODE_HELP = NodeHelp(
    description=__doc__.strip(),
    example='--ros-args -p scenario:=case2 -p rate_hz:=100.0 -p use_sim_time:=true',
    parameters=lambda: [(spec, REFERENCE_DEFAULTS[spec.name]) for spec in REFERENCE_SCHEMA])

if __name__ == '__main__':
    sys.exit(main())
