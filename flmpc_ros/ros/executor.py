"""
The executor every node of the package spins on: single-threaded, one wait set kept.

rclpy 7.1's ``SingleThreadedExecutor`` rebuilds everything on every wake: it gathers
each node's entities through callback-group filters, enters each handle's context,
allocates a wait set, creates and destroys an rcl timer for a finite ``spin_once``
timeout, and wraps every callback in a ``Task`` run as a coroutine. On this 2-core
machine that costs a few hundred microseconds per wake, more than the control step
(docs/performance.md). This executor does the same work with less:

- the entities and their handles are gathered once, and again only after the
  executor's guard condition fires, which rclpy triggers on every entity a node
  creates or destroys, and on ``add_node``/``remove_node``/``wake``;
- the wait set is allocated once per such gathering and refilled per wait (rcl_wait
  empties the slots of what was not ready);
- a timeout is rcl_wait's own, not a timer;
- plain callbacks are called directly; a callback that returns a coroutine (an
  ``async def``) becomes a ``Task`` of this executor, as in rclpy;
- one ``spin_once`` serves everything one wait found ready, not one callback;
- QoS event handlers join the wait at most every ``WAITABLE_PERIOD_S``.

What stays as rclpy does it: per node, ready timers are served before subscriptions,
then guard conditions, clients, services and waitables (QoS events), each in creation
order (the controller relies on the order of its subscriptions); a subscription whose
callback takes the message info gets it; a timer is called only if rcl says it is
ready (rclpy's workaround for cancelled timers); shutdown of the context ends
``spin_once`` with ``ExternalShutdownException``; ``spin_once`` returns once a callback
ran or its timeout passed (a wake alone, an entity added, does not end it); an exception
from a callback leaves ``spin_once``, and what else was ready is served by the next call.

It uses the same binding layer (``rclpy.impl.implementation_singleton``) as rclpy's own
executors; test/integration/test_executor.py checks each of the above over real DDS.
"""

from contextlib import ExitStack
import inspect
import time
from typing import Optional

from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException, ShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

# QoS event handlers (rclpy gives every publisher and subscription one for incompatible
# QoS) join the wait at most this often: at every wake they cost more than the control
# step's own entities, and what they report (a QoS mismatch, logged) is not urgent
WAITABLE_PERIOD_S = 0.1


class _Entities:
    """The entities of the executor's nodes at one gathering, their handles held."""

    def __init__(self, executor: 'ControlExecutor'):
        self.handles = ExitStack()  # held: a destroyed entity is freed after release
        self.per_node = []  # (timers, subscriptions, guards, clients, services, waitables)
        subscriptions, timers, clients, services, guards = [], [], [], [], []
        # a waitable (a QoS event handler) brings entities of its own into the wait set
        extra = [0] * 6  # subscriptions, guards, timers, clients, services, events
        for node in executor.get_nodes():
            kept = [self._entered(list(entities), lambda entity: entity.handle)
                    for entities in (node.timers, node.subscriptions, node.guards,
                                     node.clients, node.services)]
            # a waitable is its own context manager
            waitables = self._entered(list(node.waitables), lambda waitable: waitable)
            # (pointer, entity): the ready sets hold pointers; read once, while held
            self.per_node.append((*([(e.handle.pointer, e) for e in k] for k in kept),
                                  waitables))
            timers += kept[0]
            subscriptions += kept[1]
            guards += kept[2]
            clients += kept[3]
            services += kept[4]
            for waitable in waitables:
                counts = waitable.get_num_entities()
                for i, n in enumerate((
                        counts.num_subscriptions, counts.num_guard_conditions,
                        counts.num_timers, counts.num_clients, counts.num_services,
                        counts.num_events)):
                    extra[i] += n
        self.waitables = [w for per in self.per_node for w in per[5]]
        self.guard_handles = [g.handle for g in guards] + \
            [executor._guard.handle, executor._sigint_gc.handle]
        for handle in self.guard_handles[-2:]:
            self.handles.enter_context(handle)
        self.handles.enter_context(executor._context.handle)
        self.timer_handles = [t.handle for t in timers]
        self.subscription_handles = [s.handle for s in subscriptions]
        self.client_handles = [c.handle for c in clients]
        self.service_handles = [s.handle for s in services]
        self.wait_set = _rclpy.WaitSet(
            len(subscriptions) + extra[0], len(self.guard_handles) + extra[1],
            len(timers) + extra[2], len(clients) + extra[3], len(services) + extra[4],
            extra[5], executor._context.handle)
        self.executor_guard = executor._guard.handle.pointer
        self.waitables_due = 0.0  # monotonic time of the next wait that includes them

    def _entered(self, entities, handle_of):
        """Hold each entity's handle; return the entities still alive, in their order."""
        kept = []
        for entity in entities:
            try:
                self.handles.enter_context(handle_of(entity))
            except InvalidHandle:
                continue  # destroyed since it was listed
            kept.append(entity)
        return kept

    def wait(self, timeout_ns: int):
        """Wait; return the ready pointers per kind (timer, subscription, guard, ...)."""
        wait_set = self.wait_set
        wait_set.clear_entities()
        for handle in self.subscription_handles:
            wait_set.add_subscription(handle)
        for handle in self.client_handles:
            wait_set.add_client(handle)
        for handle in self.service_handles:
            wait_set.add_service(handle)
        for handle in self.timer_handles:
            wait_set.add_timer(handle)
        for handle in self.guard_handles:
            wait_set.add_guard_condition(handle)
        with_waitables = time.monotonic() >= self.waitables_due
        if with_waitables:
            for waitable in self.waitables:
                waitable.add_to_wait_set(wait_set)
            self.waitables_due = time.monotonic() + WAITABLE_PERIOD_S
        wait_set.wait(timeout_ns)
        ready = tuple(set(wait_set.get_ready_entities(kind)) for kind in (
            'timer', 'subscription', 'guard_condition', 'client', 'service'))
        return ready, with_waitables

    def release(self):
        self.handles.close()


class ControlExecutor(Executor):
    """A single-threaded executor with one kept wait set; see the module docstring."""

    def __init__(self, *, context=None):
        super().__init__(context=context)
        self._entities: Optional[_Entities] = None
        self._served = 0  # callbacks called, ever: whether a wait found work

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        done = super().shutdown(timeout_sec)
        self._release()
        return done

    def _release(self):
        if self._entities is not None:
            self._entities.release()
            self._entities = None

    def spin_once(self, timeout_sec: Optional[float] = None) -> None:
        """Wait up to ``timeout_sec`` (None: forever) and serve everything that is ready."""
        try:
            self._spin_once(timeout_sec)
        except ShutdownException:
            pass

    def spin_once_until_future_complete(self, future, timeout_sec=None) -> None:
        future.add_done_callback(lambda _: self.wake())
        self.spin_once(timeout_sec)

    def _spin_once(self, timeout_sec):
        # as rclpy's: wait until a callback ran or the time is up; a wake alone (the
        # executor's guard: an entity added, a node added) does not end the call
        deadline = None if timeout_sec is None or timeout_sec < 0 else \
            time.monotonic() + timeout_sec
        while True:
            if self._is_shutdown:
                raise ShutdownException()
            if self._run_tasks():
                return  # a task ran: that was this call's work, as in rclpy
            if self._entities is None:
                self._entities = _Entities(self)
            entities = self._entities
            timeout_ns = -1 if deadline is None else \
                max(0, int((deadline - time.monotonic()) * 1e9))
            try:
                (timers, subscriptions, guards, clients, services), with_waitables = \
                    entities.wait(timeout_ns)
            except InvalidHandle:
                # a callback destroyed one of these entities since they were gathered (a
                # subscription re-made on a parameter change): its handle refuses to join
                # a wait set; gather again, which lets rclpy finish destroying it
                self._release()
                continue
            if self._is_shutdown:
                raise ShutdownException()
            if not self._context.ok():
                raise ExternalShutdownException()
            served = self._served
            try:
                self._serve(entities, timers, subscriptions, guards, clients, services,
                            with_waitables)
            finally:
                if entities.executor_guard in guards:
                    self._release()  # woken: the entities may have changed; gather again
            if self._served != served or (deadline is not None and
                                          time.monotonic() >= deadline):
                return

    def _serve(self, entities, timers, subscriptions, guards, clients, services,
               with_waitables):
        wait_set = entities.wait_set
        # read before the next wait refills the wait set
        ready_waitables = [(w, w.take_data()) for w in entities.waitables
                           if w.is_ready(wait_set)] if with_waitables else ()
        for node_timers, node_subscriptions, node_guards, node_clients, node_services, \
                node_waitables in entities.per_node:
            if timers:
                for pointer, timer in node_timers:
                    if pointer in timers:
                        self._call_timer(timer)
            if subscriptions:
                for pointer, subscription in node_subscriptions:
                    if pointer in subscriptions:
                        self._call_subscription(subscription)
            if guards:
                for pointer, guard in node_guards:
                    if pointer in guards and guard.callback is not None:
                        self._call(guard.callback)
            if clients:
                for pointer, client in node_clients:
                    if pointer in clients:
                        self._call_client(client)
            if services:
                for pointer, service in node_services:
                    if pointer in services:
                        self._call_service(service)
            for waitable, data in ready_waitables:
                if waitable in node_waitables:
                    self._call(waitable.execute, data)

    def _call(self, callback, *args):
        self._served += 1
        result = callback(*args)
        if result is not None and inspect.iscoroutine(result):
            self.create_task(result)
            self._run_tasks()
        return result

    def _run_tasks(self) -> bool:
        """Run or resume the pending tasks once; return True if one ran."""
        if not self._tasks:
            return False
        with self._tasks_lock:
            tasks = list(self._tasks)
        ran = False
        for task, _, _ in tasks:
            if not task.executing() and not task.done():
                task()
                ran = True
                if task.exception() is not None:
                    raise task.exception()
        with self._tasks_lock:
            self._tasks = [entry for entry in self._tasks
                           if not entry[0].done() and not entry[0].cancelled()]
        return ran

    def _call_timer(self, timer):
        try:
            with timer.handle:
                if not timer.handle.is_timer_ready():  # a cancelled timer (rclpy's check)
                    return
                timer.handle.call_timer()
        except InvalidHandle:
            return
        self._call(timer.callback)

    def _call_subscription(self, subscription):
        try:
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type,
                                                         subscription.raw)
        except InvalidHandle:
            return
        if taken is None:
            return
        if subscription._callback_type is Subscription.CallbackType.MessageOnly:
            self._call(subscription.callback, taken[0])
        else:
            self._call(subscription.callback, *taken)

    def _call_service(self, service):
        try:
            with service.handle:
                request, header = service.handle.service_take_request(
                    service.srv_type.Request)
        except InvalidHandle:
            return
        if header is None:
            return
        self._served += 1
        response = service.callback(request, service.srv_type.Response())
        if inspect.iscoroutine(response):
            async def answer(coroutine=response):
                service.send_response(await coroutine, header)
            self.create_task(answer())
            self._run_tasks()
            return
        service.send_response(response, header)

    def _call_client(self, client):
        try:
            with client.handle:
                header, response = client.handle.take_response(client.srv_type.Response)
        except InvalidHandle:
            return
        if header is None:
            return
        try:
            future = client.get_pending_request(header.request_id.sequence_number)
        except KeyError:
            return  # the request was cancelled
        self._served += 1
        future._set_executor(self)
        future.set_result(response)
