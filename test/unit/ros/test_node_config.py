"""
Each node's own parameter file in config/ against the schema the node declares.

The nodes read their defaults from these files, so a file that lost or misspelt a
parameter, or holds a value out of range, would change a node's behaviour silently.
The reference for the names is the node's schema; for the values, its validators.
"""

from flmpc_ros.core.config import config_dir, load_node_defaults, read_parameter_file
from flmpc_ros.ros.controller_node import NODE_SCHEMA
import pytest
from sim_node.reference import REFERENCE_SCHEMA
from sim_node.sim_node import scenario_defaults, SIM_SCHEMA

NODE_FILES = [
    ('controller_node.yaml', '/**/controller', NODE_SCHEMA, set()),
    ('reference.yaml', '/**/reference', REFERENCE_SCHEMA, set()),
    # the scenario supplies these defaults, not the file
    ('sim_node.yaml', '/**/sim_node', SIM_SCHEMA, set(scenario_defaults(None))),
]


@pytest.mark.parametrize('file_name, section, schema, from_scenario', NODE_FILES)
def test_file_holds_every_declared_parameter_once_and_valid(
        file_name, section, schema, from_scenario):
    values = read_parameter_file(config_dir() / file_name, section)
    assert set(values) == {spec.name for spec in schema} - from_scenario
    for spec in schema:
        if spec.name in values:
            assert spec.validate(values[spec.name]) == values[spec.name], spec.name


@pytest.mark.parametrize('file_name', sorted(path.name for path in config_dir().glob('*.yaml')))
def test_every_shipped_file_has_only_the_wildcard_section(file_name):
    """
    Hold the precedence rule of flmpc_ros.ros.wiring: every shipped section is /**.

    rcl applies a node's keys in the order each first appeared. A /**/<node> section in
    a file given after a /** one would beat the launch's overrides, which launch_ros
    writes under /** (the hang of lockstep launches); with /** alone, overrides given
    last always win. Each file is given to its own node only (test_wiring.py).
    """
    import yaml
    document = yaml.safe_load((config_dir() / file_name).read_text())
    assert list(document) == ['/**']


def test_unknown_or_invalid_values_are_refused(tmp_path, monkeypatch):
    (tmp_path / 'flmpc.yaml').write_text((config_dir() / 'flmpc.yaml').read_text())
    bad = tmp_path / 'reference.yaml'
    monkeypatch.setenv('FLMPC_CONFIG_DIR', str(tmp_path))
    bad.write_text('/**/reference:\n  ros__parameters:\n    rate_hz: 100.0\n    rate: 1.0\n')
    with pytest.raises(ValueError, match='unknown parameter'):
        load_node_defaults('reference.yaml', '/**/reference', REFERENCE_SCHEMA)
    bad.write_text('/**/reference:\n  ros__parameters:\n    rate_hz: -5.0\n')
    with pytest.raises(ValueError, match='rate_hz'):
        load_node_defaults('reference.yaml', '/**/reference', REFERENCE_SCHEMA)
