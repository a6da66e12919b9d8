"""
Helpers for integration tests that run real ROS 2 processes over real DDS.

Network rule: every process started here, and the test process itself, uses
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the ROS_DOMAIN_ID the test
passes, so traffic stays on this machine and tests do not see each other.
Give every test its own domain id.

API (import from a test module in test/integration)::

    from support.ros_helpers import RosClient, start_node, stop

    proc = start_node('controller', domain_id=120, params={'loop_mode': 'per_state'})
    try:
        with RosClient(120) as ros:
            commands = ros.collect('command/torque', WrenchStamped, qos)
            pub = ros.publisher('state/imu', Imu, qos)
            assert ros.wait_for_subscribers(pub, timeout=10.0)
            assert ros.spin_until(lambda: len(commands) > 5, timeout=5.0)
    finally:
        stop(proc)

- ``start_node(exe, domain_id, params_file=None, ros_args=(), namespace=None,
  params=None, args=()) -> Popen`` runs ``$VIRTUAL_ENV/lib/flmpc_ros/<exe>``
  (installed by scripts/env.sh); its output goes to ``proc.log_path``
  (read it with ``read_log(proc)``, e.g. in an assertion message).
- ``stop(proc, timeout=5.0) -> int`` stops it (SIGINT, then SIGTERM, then
  SIGKILL) and returns its exit code.
- ``RosClient(domain_id)`` is a context manager with its own rclpy context,
  a node (``.node``) and an executor: ``spin_until(predicate, timeout)``,
  ``spin_for(seconds)``, ``collect(topic, msg_type, qos)``,
  ``collect_publish_times(topic, msg_type, qos)`` (pairs with DDS source
  timestamps, for ``publish_rate(published, since, until)``),
  ``wait_for_message(...)``, ``publisher(...)``, ``wait_for_subscribers(...)``,
  ``set_parameters(node, values)`` (one parameter at a time, as ROS does),
  ``set_parameters_atomically(node, values)``, ``get_parameters(node, names)``.
- Fixtures ``ros_processes`` (a ``start_node`` that stops everything at
  teardown) and ``ros_client_factory`` (a ``RosClient`` factory closed at
  teardown). pytest only sees fixtures defined or imported in the test module
  (or a conftest.py), so import them by their function names:
  ``from support.ros_helpers import ros_client_factory_fixture  # noqa: F401``.
"""

import array
import math
import os
from pathlib import Path
import statistics
import subprocess
import time
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence

from flmpc_ros.ros import processes
from flmpc_ros.ros.node_runner import call_until_answered
from lifecycle_msgs.srv import ChangeState, GetState
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

PACKAGE = 'flmpc_ros'
EXECUTABLE_WAIT_S = 10.0  # scripts/env.sh briefly removes lib/flmpc_ros while reinstalling


def ros_environment(domain_id: int, base: Optional[Mapping[str, str]] = None) -> Dict[str, str]:
    """Return a copy of ``base`` (default os.environ) confined to this machine and domain."""
    return processes.ros_environment(domain_id, base)


def executable(exe: str) -> Path:
    """Return the path of an installed executable of the package, waiting briefly for it."""
    if not os.environ.get('VIRTUAL_ENV'):
        raise RuntimeError('VIRTUAL_ENV is not set: run `source scripts/env.sh` first')
    return processes.installed_executable(exe)


def node_command(exe: str, params_file=None, ros_args: Sequence[str] = (),
                 namespace: Optional[str] = None, params: Optional[Mapping] = None,
                 args: Sequence[str] = ()) -> List[str]:
    """Build the command line ``start_node`` runs."""
    return processes.node_command(executable(exe), params_file, params, namespace,
                                  args=args, ros_args=ros_args)


def start_node(exe: str, domain_id: int, params_file=None, ros_args: Sequence[str] = (),
               namespace: Optional[str] = None, params: Optional[Mapping] = None,
               args: Sequence[str] = ()) -> subprocess.Popen:
    """
    Start ``$VIRTUAL_ENV/lib/flmpc_ros/<exe>`` on ``domain_id``, LOCALHOST only.

    ``params`` become ``-p name:=value`` (applied after ``params_file``);
    ``ros_args`` are appended after ``--ros-args``; ``args`` go before it.
    stdout and stderr go to a temporary file, ``proc.log_path``; the node runs in its
    own process group, so a signal for it never reaches pytest.
    """
    command = node_command(exe, params_file, ros_args, namespace, params, args)
    return processes.start_process(command, domain_id)


def read_log(proc: subprocess.Popen) -> str:
    """Return what a process started by ``start_node`` has printed so far."""
    return processes.read_log(proc)


def stop(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """Stop a process (SIGINT, then SIGTERM, then SIGKILL) and return its exit code."""
    return processes.stop_processes([proc], timeout)[0]


class RosClient:
    """
    An rclpy context, node and executor in the test process, on one domain.

    Use as a context manager; everything it created is destroyed on exit.
    """

    def __init__(self, domain_id: int, name: str = 'test_client'):
        self.domain_id = int(domain_id)
        self.name = name
        self.context = None
        self.node = None
        self.executor = None
        self._parameter_clients = {}
        self._lifecycle_clients = {}

    def __enter__(self) -> 'RosClient':
        # rcl reads the discovery range from the environment at init
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ.pop('ROS_STATIC_PEERS', None)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node(self.name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        return self

    def __exit__(self, *exc_info):
        self.close()

    def close(self):
        """Destroy the node and shut the context down (safe to call twice)."""
        if self.executor is not None:
            self.executor.shutdown()
            self.executor = None
        if self.node is not None:
            self.node.destroy_node()
            self.node = None
        if self.context is not None:
            self.context.try_shutdown()
            self.context = None

    # ----- spinning ----------------------------------------------------------------------

    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``predicate()`` is true; return False if ``timeout`` s pass first."""
        deadline = time.monotonic() + timeout
        while not predicate():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            self.executor.spin_once(timeout_sec=min(remaining, 0.01))
        return True

    def spin_for(self, seconds: float):
        """Spin (run callbacks and timers) for ``seconds``."""
        self.spin_until(lambda: False, seconds)

    # ----- topics ------------------------------------------------------------------------

    def publisher(self, topic: str, msg_type, qos):
        """Create a publisher on the client node."""
        return self.node.create_publisher(msg_type, topic, qos)

    def collect(self, topic: str, msg_type, qos, with_time: bool = False) -> list:
        """
        Subscribe and return the list every received message is appended to.

        With ``with_time`` the entries are ``(time.monotonic() at receipt, msg)``.
        """
        received = []

        def store(msg):
            received.append((time.monotonic(), msg) if with_time else msg)

        self.node.create_subscription(msg_type, topic, store, qos)
        return received

    def collect_publish_times(self, topic: str, msg_type, qos) -> list:
        """
        Subscribe and return the list of ``(DDS source timestamp in s, msg)`` received.

        The source timestamp is when the publisher wrote the sample (system clock), so
        rates measured from it do not depend on this process's delivery delays: a backlog
        drained in one burst after the test spun late keeps its real times.
        """
        received = []
        self.node.create_subscription(
            msg_type, topic,
            lambda msg, info: received.append((info['source_timestamp'] * 1e-9, msg)), qos)
        return received

    def wait_for_message(self, topic: str, msg_type, qos, timeout: float,
                         predicate: Optional[Callable[[Any], bool]] = None):
        """Return the first message on ``topic`` (matching ``predicate``), or None on timeout."""
        found = []

        def check(msg):
            if not found and (predicate is None or predicate(msg)):
                found.append(msg)

        subscription = self.node.create_subscription(msg_type, topic, check, qos)
        try:
            self.spin_until(lambda: bool(found), timeout)
        finally:
            self.node.destroy_subscription(subscription)
        return found[0] if found else None

    def wait_for_subscribers(self, publisher, timeout: float, count: int = 1) -> bool:
        """Spin until ``publisher`` has ``count`` matched subscriptions."""
        return self.spin_until(lambda: publisher.get_subscription_count() >= count, timeout)

    def wait_for_publishers(self, topic: str, timeout: float, count: int = 1) -> bool:
        """Spin until ``topic`` (resolved against the client's namespace) has publishers."""
        return self.spin_until(lambda: self.node.count_publishers(topic) >= count, timeout)

    # ----- parameters --------------------------------------------------------------------

    def _parameter_client(self, node_name: str, timeout: float) -> AsyncParameterClient:
        client = self._parameter_clients.get(node_name)
        if client is None:
            client = AsyncParameterClient(self.node, node_name)
            self._parameter_clients[node_name] = client
        if not self.spin_until(client.services_are_ready, timeout):
            raise TimeoutError(f'parameter services of {node_name} not available')
        return client

    def _call(self, send: Callable[[], Any], timeout: float, what: str):
        """Send an idempotent request until answered (see lifecycle.call_until_answered)."""
        response = call_until_answered(self.executor, send, timeout)
        if response is None:
            raise TimeoutError(f'{what}: no response within {timeout} s')
        return response

    def set_parameters(self, node_name: str, values: Mapping[str, Any],
                       timeout: float = 5.0) -> list:
        """
        Call ``<node_name>/set_parameters``; return one SetParametersResult per value.

        Values are typed from Python: float -> double, list of floats -> double
        array (write 1.0, not 1, for a double).
        """
        client = self._parameter_client(node_name, timeout)
        response = self._call(lambda: client.set_parameters(_parameters(values)), timeout,
                              'set_parameters')
        return list(response.results)

    def set_parameters_atomically(self, node_name: str, values: Mapping[str, Any],
                                  timeout: float = 5.0):
        """Call ``<node_name>/set_parameters_atomically``; return one SetParametersResult."""
        client = self._parameter_client(node_name, timeout)
        response = self._call(lambda: client.set_parameters_atomically(_parameters(values)),
                              timeout, 'set_parameters_atomically')
        return response.result

    def get_parameters(self, node_name: str, names: Iterable[str],
                       timeout: float = 5.0) -> Dict[str, Any]:
        """Call ``<node_name>/get_parameters``; return plain Python values by name."""
        names = list(names)
        client = self._parameter_client(node_name, timeout)
        response = self._call(lambda: client.get_parameters(names), timeout, 'get_parameters')
        values = {}
        for name, message in zip(names, response.values):
            value = Parameter.from_parameter_msg(ParameterMsg(name=name, value=message)).value
            # array parameters arrive as array.array
            values[name] = list(value) if isinstance(value, (array.array, list, tuple)) else value
        return values

    # ----- lifecycle ----------------------------------------------------------------------

    def _lifecycle_client(self, node_name: str, service: str, srv_type, timeout: float):
        key = (node_name, service)
        client = self._lifecycle_clients.get(key)
        if client is None:
            client = self.node.create_client(srv_type, f'{node_name}/{service}')
            self._lifecycle_clients[key] = client
        if not self.spin_until(client.service_is_ready, timeout):
            raise TimeoutError(f'{node_name}/{service} not available')
        return client

    def lifecycle_state(self, node_name: str, timeout: float = 5.0) -> str:
        """Call ``<node_name>/get_state``; return the state's label."""
        client = self._lifecycle_client(node_name, 'get_state', GetState, timeout)
        response = self._call(lambda: client.call_async(GetState.Request()), timeout,
                              'get_state')
        return response.current_state.label

    def change_state(self, node_name: str, transition, timeout: float = 5.0):
        """
        Call ``<node_name>/change_state`` once; return (success, time of the answer).

        ``transition`` is a Transition id or label. A transition is not idempotent, so it
        is sent once; the state is read first (an idempotent call, re-sent until
        answered), which also lets the node's services discover this client.
        """
        self.lifecycle_state(node_name, timeout)
        client = self._lifecycle_client(node_name, 'change_state', ChangeState, timeout)
        request = ChangeState.Request()
        if isinstance(transition, str):
            request.transition.label = transition
        else:
            request.transition.id = int(transition)
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout):
            raise TimeoutError(f'{node_name}/change_state {transition!r}: no answer')
        return future.result().success, time.monotonic()


def publish_rate(published: Sequence, since: float, until: float) -> float:
    """
    Return the publisher's rate (Hz) over [since, until] (system time, s).

    ``published`` holds ``(source timestamp in s, msg)`` pairs (``collect_publish_times``).
    The rate is 1 / the median interval, so one stall of either process does not move it;
    with fewer than three samples in the window it is 0.
    """
    times = sorted(t for t, _ in published if since <= t <= until)
    if len(times) < 3:
        return 0.0
    interval = statistics.median(b - a for a, b in zip(times, times[1:]))
    return 1.0 / interval if interval > 0.0 else math.inf


def _parameters(values: Mapping[str, Any]) -> List[Parameter]:
    return [Parameter(name, value=list(value) if isinstance(value, tuple) else value)
            for name, value in values.items()]


@pytest.fixture(name='ros_processes')
def ros_processes_fixture():
    """Yield ``start_node``; every process it started is stopped at teardown."""
    started = []

    def start(*args, **kwargs):
        proc = start_node(*args, **kwargs)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        stop(proc)


@pytest.fixture(name='ros_client_factory')
def ros_client_factory_fixture():
    """Yield ``make(domain_id, name='test_client') -> RosClient`` (entered, closed later)."""
    clients = []

    def make(domain_id: int, name: str = 'test_client') -> RosClient:
        client = RosClient(domain_id, name).__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.close()


LEVEL_QUAT = (0.0, 0.0, 0.0, 1.0)  # ROS orientation: level, facing east (ROS yaw 0)


def imu_msg(ros, q_xyzw=LEVEL_QUAT, rates_flu=(0.0, 0.0, 0.0), stamp_ns_value=None,
            frame_id: str = 'base_link'):
    """Build a state Imu (orientation, body rates FLU); stamped now unless given (ns)."""
    from rclpy.time import Time
    from sensor_msgs.msg import Imu
    msg = Imu()
    if stamp_ns_value is None:
        msg.header.stamp = ros.node.get_clock().now().to_msg()
    else:
        msg.header.stamp = Time(nanoseconds=int(stamp_ns_value)).to_msg()
    msg.header.frame_id = frame_id
    o = msg.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q_xyzw)
    w = msg.angular_velocity
    w.x, w.y, w.z = (float(v) for v in rates_flu)
    return msg


def vector_msg(ros, values):
    """Build a Vector3Stamped stamped now (a REP 103 roll/pitch/yaw setpoint, a rate)."""
    from geometry_msgs.msg import Vector3Stamped
    msg = Vector3Stamped()
    msg.header.stamp = ros.node.get_clock().now().to_msg()
    msg.vector.x, msg.vector.y, msg.vector.z = (float(v) for v in values)
    return msg
