"""flmpc_ros.ros.controller_status: the status both bridges gate on, written and read back."""

import math

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from flmpc_ros.ros import controller_status
from flmpc_ros.ros.controller_status import ControllerStatus
import pytest


@pytest.mark.parametrize('status', [
    ControllerStatus(True, False, 0.004, True, False),
    ControllerStatus(True, False, 0.0, None, True),
    ControllerStatus(False, True, math.inf, False, False),
    ControllerStatus(False, False, 0.01, None, False),
])
def test_round_trip_through_the_message(status):
    msg = controller_status.to_message(status, DiagnosticStatus, KeyValue)
    assert controller_status.from_message(msg) == status
    assert (msg.level == DiagnosticStatus.OK) == (status.reason() == '')


def test_only_a_fresh_controlling_status_allows_a_stream():
    assert ControllerStatus(True, False, 0.01, False, False).reason() == ''
    # the watchdog's zero torque: the state is older than the controller's timeout
    assert ControllerStatus(False, True, 0.6, True, False).reason().startswith(
        'controller stale')
    assert ControllerStatus(False, True, math.inf, None, False).reason() == \
        'controller stale (its state: none)'
    assert ControllerStatus(False, False, 0.0, None, False).reason() == \
        'controller not controlling'


@pytest.mark.parametrize('values', [
    [('controlling', 'True'), ('stale', 'False'), ('state_age_s', '0.1'),
     ('engaged', 'True')],                                              # recovery missing
    [('controlling', 'yes'), ('stale', 'False'), ('state_age_s', '0.1'),
     ('engaged', 'True'), ('recovery', 'False')],
    [('controlling', 'True'), ('stale', 'False'), ('state_age_s', 'nan'),
     ('engaged', 'True'), ('recovery', 'False')],
    [('controlling', 'True'), ('stale', 'False'), ('state_age_s', '-1'),
     ('engaged', 'True'), ('recovery', 'False')],
])
def test_a_malformed_status_is_refused(values):
    with pytest.raises(ValueError):
        controller_status.from_values(values)


def test_another_diagnostic_is_not_a_status():
    with pytest.raises(ValueError):
        controller_status.from_message(DiagnosticStatus(name='px4_dds_bridge'))
