"""
Lifecycle (managed) nodes: what the controller and the bridge share when ``managed`` is true.

rclpy's ``LifecycleNodeMixin`` can be initialised on a node that is already built, so a
node reads its ``managed`` parameter first and becomes a lifecycle node only when asked.
With ``managed`` false it has no lifecycle services and starts as it always did.

rclpy 7.1.6 does not answer a transition that is invalid in the current state: its state
machine raises inside the ChangeState service (ros2/rclpy#1209, fixed after this wheel),
so the caller waits forever. ``make_managed`` puts a check in front of that service: such
a request is refused (``success`` false), logged and counted, and the node stays where it
is.

``ManagedNode`` is what both nodes share: start as a lifecycle node or configure at once,
configure / cleanup / shutdown / error processing through the node's ``_configure`` and
``_tear_down``, and the entities a managed node creates in ``_configure`` (lifecycle
publishers through ``make_publisher``, subscriptions, timers), kept so that
``_destroy_kept`` undoes them. Each node adds its own activate and deactivate.
"""

from typing import Tuple

from rclpy.lifecycle import LifecycleNodeMixin, TransitionCallbackReturn

SUCCESS = TransitionCallbackReturn.SUCCESS
UNCONFIGURED, INACTIVE, ACTIVE = 'unconfigured', 'inactive', 'active'


class ManagedNode(LifecycleNodeMixin):
    """
    The lifecycle part of a node that may be managed; mix in before ``rclpy.node.Node``.

    The node provides ``_configure()`` (build everything; unmanaged nodes call it at
    start), ``_tear_down()`` (its inverse, safe on a partial configure) and may provide
    ``_after_configure()`` (managed only: e.g. warming up).
    """

    def start(self, managed: bool, summary: str) -> None:
        """Become a lifecycle node (``managed``) or configure at once; log ``summary``."""
        if managed:
            make_managed(self)
            self.get_logger().info(f'{summary}; managed: unconfigured until configured')
        else:
            self._configure()
            self.get_logger().info(summary)

    def _after_configure(self) -> None:
        """Do what a managed node does once configured (nothing by default)."""

    # ----- what configure creates (the node has ``managed``) -------------------------------

    def _keep(self, destroy, entity):
        """Remember ``entity`` for the tear-down of a managed node; return it."""
        if self.managed:
            self.__dict__.setdefault('_kept', []).append((destroy, entity))
        return entity

    def _destroy_kept(self) -> None:
        """Destroy what ``_keep`` remembered, newest first."""
        for destroy, entity in reversed(self.__dict__.pop('_kept', [])):
            destroy(entity)

    def make_publisher(self, msg_type, name: str, qos):
        """Create a publisher; managed: a lifecycle one, which drops all while inactive."""
        if self.managed:
            return self._keep(self.destroy_lifecycle_publisher,
                              self.create_lifecycle_publisher(msg_type, name, qos))
        return self.create_publisher(msg_type, name, qos)

    def destroy_made_publisher(self, publisher) -> None:
        """Destroy one publisher ``make_publisher`` made now (and forget it if kept)."""
        kept = self.__dict__.get('_kept', [])
        for index, (destroy, entity) in enumerate(kept):
            if entity is publisher:
                del kept[index]
                destroy(entity)
                return
        self.destroy_publisher(publisher)

    def _subscription(self, msg_type, name: str, callback, qos):
        return self._keep(self.destroy_subscription,
                          self.create_subscription(msg_type, name, callback, qos))

    def _timer(self, period: float, callback):
        return self._keep(self.destroy_timer, self.create_timer(period, callback))

    def on_configure(self, state):
        self._configure()
        self._after_configure()
        return super().on_configure(state)

    def on_cleanup(self, state):
        self._tear_down()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        self._tear_down()
        return super().on_shutdown(state)

    def on_error(self, state):
        """Drop what a failed transition built and go back to unconfigured."""
        self.get_logger().error(f'lifecycle transition failed from {state.label}: '
                                'back to unconfigured')
        self._tear_down()
        return SUCCESS


def make_managed(node) -> None:
    """Give ``node`` (a Node subclass of LifecycleNodeMixin) its lifecycle state machine."""
    LifecycleNodeMixin.__init__(node)
    node.refused_transitions = 0
    service = node._service_change_state  # the mixin's own service: see the module docstring
    take = service.callback

    def change_state(request, response):
        transition = request.transition
        available = node._state_machine.available_transitions
        ids = {description[0] for description in available}
        labels = {description[1] for description in available}
        if (transition.label and transition.label not in labels) or \
                (not transition.label and transition.id not in ids):
            node.refused_transitions += 1
            what = transition.label or f'id {transition.id}'
            node.get_logger().warning(
                f'refused transition {what} in state {current_state(node)[1]}: '
                f"valid here: {', '.join(sorted(labels)) or 'none'}")
            response.success = False
            return response
        return take(request, response)

    service.callback = change_state


def current_state(node) -> Tuple[int, str]:
    """Return the (id, label) of a managed node's lifecycle state."""
    return tuple(node._state_machine.current_state)
