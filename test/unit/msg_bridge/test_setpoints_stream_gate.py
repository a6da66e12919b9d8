"""
msg_bridge.setpoints.StreamGate: the one rule both bridges stream by, cause by cause.

Times are plain monotonic seconds; the setpoints are a real ``SetpointCache``.
"""

import math

from flmpc_ros.ros.controller_status import ControllerStatus
from msg_bridge.setpoints import SetpointCache, Stamped, StreamGate, ThrustInput
import pytest

TIMEOUT = 0.2
CONTROLLING = ControllerStatus(True, False, 0.004, True, False)


def ready(now=10.0):
    """Return a gate and setpoints that allow the stream at ``now``."""
    gate = StreamGate(state_timeout=TIMEOUT, status_timeout=TIMEOUT)
    gate.status = Stamped(CONTROLLING, now - 0.01)
    setpoints = SetpointCache(('torque',), TIMEOUT, ThrustInput(False, 0.5))
    setpoints.torque = Stamped(((0.0, 0.0, 0.0), False), now - 0.01)
    return gate, setpoints


def test_all_fresh_streams():
    gate, setpoints = ready()
    assert gate.check(10.0, 0.01, setpoints) == ('', '', True)
    assert gate.check(10.0, 0.01, setpoints)[2] is False   # no change, no second warning


@pytest.mark.parametrize('state_age, cause', [
    (math.inf, 'no_state'), (TIMEOUT + 1e-3, 'state_stale'), (-0.5, 'state_stale')])
def test_the_vehicle_state_comes_first(state_age, cause):
    gate, setpoints = ready()
    assert gate.check(10.0, state_age, setpoints)[0] == cause
    assert gate.counts[cause] == 1
    assert gate.check(10.0, TIMEOUT, setpoints)[0] == ''   # exactly the timeout is fresh


def test_no_old_or_unwilling_controller_streams():
    gate, setpoints = ready()
    gate.status = None
    assert gate.check(10.0, 0.01, setpoints)[:2] == (
        'controller_stale', 'no controller/status from the controller')
    gate.status = Stamped(CONTROLLING, 10.0 - TIMEOUT - 1e-3)       # a dead controller
    assert gate.check(10.0, 0.01, setpoints)[0] == 'controller_stale'
    # alive, but its outputs are the watchdog's zero torque
    gate.status = Stamped(ControllerStatus(False, True, 0.3, True, False), 9.99)
    cause, text, _ = gate.check(10.0, 0.01, setpoints)
    assert cause == 'controller_stale' and text.startswith('controller stale')
    assert gate.counts['controller_stale'] == 3


def test_the_status_timeout_has_a_floor_of_some_status_periods():
    from flmpc_ros.ros import topics
    gate = StreamGate(state_timeout=0.1, status_timeout=0.05)
    assert gate.status_timeout == pytest.approx(4 * topics.CONTROLLER_STATUS_PERIOD_S)
    gate.status_timeout = 1.0
    assert gate.status_timeout == 1.0


def test_stale_setpoints_and_resumption():
    gate, setpoints = ready()
    setpoints.torque = Stamped(((0.0, 0.0, 0.0), False), 10.0 - TIMEOUT - 1e-3)
    assert gate.check(10.0, 0.01, setpoints)[:2] == ('setpoints_stale', 'torque setpoint stale')
    setpoints.torque = Stamped(((0.0, 0.0, 0.0), False), 10.0)
    assert gate.check(10.0, 0.01, setpoints) == ('', '', True)
    assert gate.diagnostic_values() == {'not_streamed.no_state': 0,
                                        'not_streamed.state_stale': 0,
                                        'not_streamed.controller_stale': 0,
                                        'not_streamed.setpoints_stale': 1}
