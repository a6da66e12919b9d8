"""
sim_node's settings against what its files say.

The payload scenario's one plant change, and the ranges written beside each parameter in
config/sim_node.yaml. The references are the files themselves, read here with yaml and a
regular expression: the scenario's ``plant_changes`` entry, the ``[low, high]`` of a comment.
"""

from pathlib import Path
import re

from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
import pytest
from sim_node.sim_node import scenario_defaults, SIM_SCHEMA
import yaml

CONFIG = Path(__file__).resolve().parents[3] / 'config'
SPECS = {spec.name: spec for spec in SIM_SCHEMA}
# "name: value   # units, [low, high]: text" (a round bracket: that end is open)
RANGE = re.compile(r'^\s+(\w+):\s*[^#]*#[^,]*,\s*[\[(]\s*([-+.\de]+),\s*([-+.\de]+)\s*[\])]:')


def documented_ranges():
    """Return {name: (low, high)} from the comments of config/sim_node.yaml."""
    ranges = {}
    for line in (CONFIG / 'sim_node.yaml').read_text().splitlines():
        match = RANGE.match(line)
        if match and match.group(1) in SPECS:
            ranges[match.group(1)] = (float(match.group(2)), float(match.group(3)))
    return ranges


def test_a_scenario_with_one_plant_change_gives_its_time_and_scale():
    path = builtin_scenario_path('payload')
    [change] = yaml.safe_load(Path(path).read_text())['plant_changes']
    defaults = scenario_defaults(load_scenario(path))
    assert defaults['inertia_change_time_s'] == change['time_s']
    scale = change['inertia_scale']
    assert defaults['inertia_change_scale'] == tuple(
        scale.get(name, 1.0) for name in ('ixx', 'iyy', 'izz'))


@pytest.mark.parametrize('name', ['lockstep_wait_subscribers', 'realtime_wait_subscribers',
                                  'lockstep_timeout_s', 'control_period_s', 'rate_hz'])
def test_the_schema_range_is_the_documented_one(name):
    low, high = documented_ranges()[name]
    assert (SPECS[name].low, SPECS[name].high) == (low, high)
    SPECS[name].validate(int(high) if SPECS[name].kind == 'int' else high)  # the bound is valid
