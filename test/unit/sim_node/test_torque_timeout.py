"""sim_node's torque timeout in real time: a silent controller no longer drives the plant."""

from flmpc_ros.core.config import load_node_defaults
from sim_node.sim_node import SIM_SCHEMA, timed_out

SPEC = {spec.name: spec for spec in SIM_SCHEMA}['torque_timeout_s']


def test_a_command_older_than_the_timeout_has_timed_out():
    assert not timed_out(None, 100.0, 0.1)          # no command yet: nothing to time out
    assert not timed_out(10.0, 10.1, 0.1)           # exactly the timeout: still in effect
    assert timed_out(10.0, 10.1000001, 0.1)
    assert not timed_out(10.0, 1e6, 0.0)            # 0: held forever (the old behaviour)


def test_the_parameter_is_declared_with_units_and_range_and_shipped():
    assert SPEC.units == 's' and SPEC.low == 0.0 and SPEC.high == 600.0
    defaults = load_node_defaults('sim_node.yaml', '/**/sim_node', SIM_SCHEMA)
    assert 0.0 < defaults['torque_timeout_s'] <= 1.0
