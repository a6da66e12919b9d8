"""
ControlExecutor, the executor every node of the package spins on, over real DDS.

The node under test spins on a ``ControlExecutor`` in this process, on a context of its
own; the peers (publishers, services, parameter clients) are a ``RosClient`` on another
context, as another process would be, on the same private domain (LOCALHOST). What is
checked is what rclpy's SingleThreadedExecutor does and the package relies on: messages
with and without their info, subscriptions served in creation order, timers (cancel,
reset), services and clients (parameters, a coroutine service), guard conditions,
entities created and destroyed while spinning, QoS events, a callback's exception, and
stopping: shutdown and signals end even an untimed spin (rclpy 7.1.6's EventsExecutor
does not, which is why the package has its own; docs/performance.md).
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from flmpc_ros.ros import executor as executor_module
from flmpc_ros.ros.executor import ControlExecutor
from flmpc_ros.ros.node_runner import call_until_answered
import pytest
import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32
from std_srvs.srv import Trigger
from support.ros_helpers import ros_environment, RosClient

pytestmark = pytest.mark.integration

# deep enough for every burst a test sends: KEEP_LAST would drop what is not yet acked
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


class Spun:
    """A node on its own context and a ControlExecutor, spun here or in a thread."""

    def __init__(self, domain_id: int, name: str = 'spun'):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = ControlExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = None
        self.errors = []

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def spin_in_thread(self):
        def spin():
            while not self._stop.is_set() and self.context.ok():
                try:
                    self.executor.spin_once(timeout_sec=0.05)
                except ExternalShutdownException:
                    return
                except Exception as error:  # noqa: BLE001 - the test reads them
                    self.errors.append(error)
        self._thread = threading.Thread(target=spin)
        self._thread.start()

    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def spun_factory():
    made = []

    def make(domain_id, name='spun'):
        made.append(Spun(domain_id, name))
        return made[-1]
    yield make
    for spun in made:
        spun.close()


def _publish_when_matched(peer, publisher, values, timeout=20.0):
    assert peer.wait_for_subscribers(publisher, timeout)
    for value in values:
        publisher.publish(Int32(data=value))


def test_messages_arrive_in_order_with_and_without_their_info(spun_factory):
    spun = spun_factory(192)
    plain, with_info = [], []
    spun.node.create_subscription(Int32, 'plain', lambda msg: plain.append(msg.data), RELIABLE)
    spun.node.create_subscription(
        Int32, 'with_info', lambda msg, info: with_info.append((msg.data, info)), RELIABLE)
    with RosClient(192) as peer:
        first, second = peer.publisher('plain', Int32, RELIABLE), \
            peer.publisher('with_info', Int32, RELIABLE)
        spun.spin_in_thread()
        _publish_when_matched(peer, first, range(200))
        _publish_when_matched(peer, second, range(50))
        deadline = time.monotonic() + 10.0
        while (len(plain) < 200 or len(with_info) < 50) and time.monotonic() < deadline:
            time.sleep(0.02)
    assert plain == list(range(200))
    assert [value for value, _ in with_info] == list(range(50))
    for _, info in with_info:
        # the middleware's times, as rclpy gives them to a callback that takes the info
        assert info['source_timestamp'] > 0 and info['received_timestamp'] > 0
        assert info['received_timestamp'] >= info['source_timestamp'] - 10**9
    assert not spun.errors


def test_subscriptions_ready_together_are_served_in_creation_order(spun_factory):
    spun = spun_factory(193)
    served = []
    # created first, published to second: the order served is the order created
    spun.node.create_subscription(Int32, 'first', lambda m: served.append('first'), RELIABLE)
    spun.node.create_subscription(Int32, 'second', lambda m: served.append('second'), RELIABLE)
    with RosClient(193) as peer:
        first, second = peer.publisher('first', Int32, RELIABLE), \
            peer.publisher('second', Int32, RELIABLE)
        assert spun.spin_until(lambda: first.get_subscription_count() and
                               second.get_subscription_count(), 20.0)
        # the executor gathers its entities after discovery woke it; then both arrive
        # while it does not wait, and one spin_once serves both
        spun.executor.spin_once(timeout_sec=0.2)
        for round_ in range(5):
            second.publish(Int32(data=round_))
            first.publish(Int32(data=round_))
            time.sleep(0.3)
            spun.executor.spin_once(timeout_sec=1.0)
    assert served == ['first', 'second'] * 5


def test_timers_fire_at_their_period_and_obey_cancel_and_reset(spun_factory):
    spun = spun_factory(194)
    fast, cancelled = [], []
    spun.node.create_timer(0.02, lambda: fast.append(time.monotonic()))
    stopped = spun.node.create_timer(0.02, lambda: cancelled.append(1))
    stopped.cancel()
    started = time.monotonic()
    spun.spin_until(lambda: time.monotonic() - started > 1.0, 2.0)
    # 50 periods in 1 s; a loaded machine may lose a few, never gain
    assert 40 <= len(fast) <= 51, len(fast)
    assert not cancelled
    # reset before each period ends: the timer never fires
    watchdog = []
    reset_me = spun.node.create_timer(0.2, lambda: watchdog.append(1))
    until = time.monotonic() + 1.0
    while time.monotonic() < until:
        reset_me.reset()
        spun.executor.spin_once(timeout_sec=0.05)
    assert not watchdog
    spun.spin_until(lambda: watchdog, 1.0)
    assert watchdog == [1]


def test_parameter_services_and_a_coroutine_service_answer_a_peer(spun_factory):
    spun = spun_factory(195, 'served')
    spun.node.declare_parameter('gain', 1.5)

    async def trigger(request, response):
        response.success, response.message = True, 'from a coroutine'
        return response
    spun.node.create_service(Trigger, 'coroutine_service', trigger)
    spun.spin_in_thread()
    with RosClient(195) as peer:
        assert peer.get_parameters('served', ['gain']) == {'gain': 1.5}
        peer.set_parameters('served', {'gain': 2.5})
        assert spun.node.get_parameter('gain').value == 2.5
        client = peer.node.create_client(Trigger, 'coroutine_service')
        assert peer.spin_until(client.service_is_ready, 20.0)
        response = call_until_answered(
            peer.executor, lambda: client.call_async(Trigger.Request()), 10.0)
    assert response is not None and response.message == 'from a coroutine'
    assert not spun.errors


def test_a_client_on_it_gets_its_response_and_done_callbacks_run(spun_factory):
    spun = spun_factory(196, 'caller')
    with RosClient(196, 'server') as peer:
        peer.node.create_service(
            Trigger, 'ask', lambda req, res: setattr(res, 'message', 'answered') or res)
        stop = threading.Event()
        serving = threading.Thread(target=lambda: peer.spin_until(stop.is_set, 30.0))
        serving.start()
        try:
            client = spun.node.create_client(Trigger, 'ask')
            assert spun.spin_until(client.service_is_ready, 20.0)
            done = []
            future_holder = []

            def send():
                future = client.call_async(Trigger.Request())
                future.add_done_callback(lambda f: done.append(f.result().message))
                future_holder.append(future)
                return future
            response = call_until_answered(spun.executor, send, 10.0)
            spun.spin_until(lambda: done, 2.0)
        finally:
            stop.set()
            serving.join()
    assert response is not None and response.message == 'answered'
    assert 'answered' in done


def test_a_guard_condition_triggered_from_another_thread_runs_its_callback(spun_factory):
    spun = spun_factory(197)
    called = []
    guard = spun.node.create_guard_condition(lambda: called.append(time.monotonic()))
    spun.spin_in_thread()
    time.sleep(0.2)
    guard.trigger()
    deadline = time.monotonic() + 2.0
    while not called and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(called) == 1


def test_entities_made_and_destroyed_while_spinning_are_taken_up_and_dropped(spun_factory):
    spun = spun_factory(198)
    late, ticks = [], []
    with RosClient(198) as peer:
        publisher = peer.publisher('late', Int32, RELIABLE)
        spun.spin_in_thread()
        time.sleep(0.3)  # the executor waits on what it gathered before
        # created from another thread while it waits: the node wakes it to gather again
        subscription = spun.node.create_subscription(
            Int32, 'late', lambda msg: late.append(msg.data), RELIABLE)
        timer = spun.node.create_timer(0.05, lambda: ticks.append(1))
        _publish_when_matched(peer, publisher, range(10))
        deadline = time.monotonic() + 5.0
        while (len(late) < 10 or not ticks) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert late == list(range(10))
        assert ticks  # its first period ends 50 ms after it was made
        spun.node.destroy_subscription(subscription)
        spun.node.destroy_timer(timer)
        time.sleep(0.3)
        ticks_after, late_after = len(ticks), len(late)
        for value in range(10, 20):
            publisher.publish(Int32(data=value))
        time.sleep(0.5)
    assert len(late) == late_after and len(ticks) <= ticks_after + 1
    assert not spun.errors


def test_an_entity_a_callback_replaces_is_dropped_and_its_successor_served(
        spun_factory, monkeypatch):
    # a parameter change re-makes the controller's subscriptions inside a service callback:
    # the old one's QoS event handler, still in the kept list, refuses to join the next wait
    # (destruction requested), which must not make every later wait fail. Every wait takes
    # the QoS events here, so that the next one after the change does
    monkeypatch.setattr(executor_module, 'WAITABLE_PERIOD_S', 0.0)
    spun = spun_factory(206)
    old, new, raised = [], [], []
    holder = {'subscription': spun.node.create_subscription(
        Int32, 'numbers', lambda msg: old.append(msg.data), RELIABLE)}

    def replace():
        spun.node.destroy_timer(holder.pop('timer'))
        spun.node.destroy_subscription(holder.pop('subscription'))
        holder['subscription'] = spun.node.create_subscription(
            Int32, 'numbers_again', lambda msg: new.append(msg.data), RELIABLE)
    holder['timer'] = spun.node.create_timer(0.05, replace)
    with RosClient(206) as peer:
        publisher = peer.publisher('numbers_again', Int32, RELIABLE)
        published = False
        deadline = time.monotonic() + 20.0
        while len(new) < 10 and time.monotonic() < deadline:
            try:
                spun.executor.spin_once(timeout_sec=0.05)
            except Exception as error:  # noqa: BLE001 - the test counts them
                raised.append(error)
            if not published and publisher.get_subscription_count():
                for value in range(10):
                    publisher.publish(Int32(data=value))
                published = True
    assert not raised, raised[:3]
    assert new == list(range(10)) and not old


def test_an_incompatible_qos_event_reaches_its_callback(spun_factory):
    spun = spun_factory(200)
    events = []
    spun.node.create_subscription(
        Int32, 'mismatch', lambda msg: None, RELIABLE,
        event_callbacks=SubscriptionEventCallbacks(
            incompatible_qos=lambda event: events.append(event.total_count)))
    with RosClient(200) as peer:
        peer.publisher('mismatch', Int32, BEST_EFFORT)  # a reliable reader cannot match it
        assert spun.spin_until(lambda: events, 20.0)
    assert events[0] >= 1


def test_an_exception_leaves_spin_once_and_the_next_call_serves_the_rest(spun_factory):
    spun = spun_factory(201)
    taken = []

    def on_message(msg):
        taken.append(msg.data)
        if msg.data == 1:
            raise RuntimeError('injected')
    spun.node.create_subscription(Int32, 'numbers', on_message, RELIABLE)
    with RosClient(201) as peer:
        publisher = peer.publisher('numbers', Int32, RELIABLE)
        assert spun.spin_until(lambda: publisher.get_subscription_count(), 20.0)
        for value in range(3):
            publisher.publish(Int32(data=value))
        raised = 0
        deadline = time.monotonic() + 5.0
        while len(taken) < 3 and time.monotonic() < deadline:
            try:
                spun.executor.spin_once(timeout_sec=0.1)
            except RuntimeError:
                raised += 1
    assert taken == [0, 1, 2] and raised == 1


def test_shutdown_from_another_thread_ends_an_untimed_spin_once():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=202)
    node = rclpy.create_node('waiting', context=context)
    executor = ControlExecutor(context=context)
    executor.add_node(node)
    outcome = []

    def wait_forever():
        try:
            executor.spin_once()  # no timeout: only the shutdown can end it
            outcome.append('returned')
        except ExternalShutdownException:
            outcome.append('external shutdown')
    waiter = threading.Thread(target=wait_forever)
    waiter.start()
    time.sleep(0.5)
    assert waiter.is_alive()
    started = time.monotonic()
    rclpy.shutdown(context=context)
    waiter.join(timeout=5.0)
    assert not waiter.is_alive() and outcome
    assert time.monotonic() - started < 2.0
    executor.shutdown()


SPIN_FOREVER = """
import faulthandler, signal
faulthandler.register(signal.SIGUSR1)  # a hung spin says where it hangs (the test asks)
import rclpy
from flmpc_ros.ros import executor as executor_module
from flmpc_ros.ros.executor import ControlExecutor
rclpy.init()
node = rclpy.create_node('signalled')
executor = ControlExecutor()
executor.add_node(node)
print('spinning', flush=True)
try:
    while rclpy.ok():
        executor.spin_once()
except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
    pass
print('stopped', flush=True)
"""


@pytest.mark.serial  # its timing bound assumes no other worker on the cores
@pytest.mark.parametrize('signal_number', [signal.SIGINT, signal.SIGTERM],
                         ids=['SIGINT', 'SIGTERM'])
def test_a_signal_ends_an_untimed_spin_in_its_own_process(tmp_path: Path, signal_number):
    script = tmp_path / 'spin_forever.py'
    script.write_text(SPIN_FOREVER)
    process = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True,
                               env=ros_environment(203, os.environ))
    try:
        assert process.stdout.readline().strip() == 'spinning'
        time.sleep(0.5)
        started = time.monotonic()
        process.send_signal(signal_number)
        try:
            out, _ = process.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.send_signal(signal.SIGUSR1)  # its threads' stacks, to stderr
            time.sleep(1.0)
            process.kill()
            _, err = process.communicate()
            pytest.fail(f'{signal_number.name} did not end the spin in 10 s; its stacks:\n{err}')
    finally:
        if process.poll() is None:
            process.kill()
    assert 'stopped' in out and process.returncode == 0
    assert time.monotonic() - started < 5.0
