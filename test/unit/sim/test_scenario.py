"""
Tests of flmpc_ros.sim.scenario: parsing, reference evaluation and validation.

References are evaluated against the formulas of the scenario format typed again
here (step, steps, sine, constant); every malformed document must raise
ValueError naming both the file and the offending field.
"""

import copy
import math

from flmpc_ros.core.config import TORQUE_CONTROLLER_NAMES
from flmpc_ros.sim.scenario import AXES, builtin_scenario_path, load_scenario, parse_scenario
import numpy as np
import pytest
import yaml

VALID = {
    'name': 'demo-1',
    'description': 'a test scenario',
    'duration_s': 4.0,
    'plant_rate_hz': 2000,
    'initial_state': [0.1, -0.2, 0.3, 0.0, 0.5, -0.5],
    'reference': {
        'roll': {'type': 'step', 'value': 0.2, 'time_s': 0.5, 'initial': -0.1},
        'pitch': {'type': 'sine', 'amplitude': 0.5, 'frequency_hz': 0.2,
                  'phase_rad': 0.3, 'offset': 0.05},
        'yaw': {'type': 'steps', 'times_s': [0.0, 2.5, 3.0], 'values': [1.0, 0.0, 0.0],
                'initial': 0.4},
    },
    'noise': {'angle_std_rad': [0.01, 0.02, 0.03], 'rate_std_rad_s': [0.0, 0.1, 0.0],
              'seed': 7},
    'disturbance': {'torque_nm': [0.01, 0.0, -0.02], 'torque_std_nm': [0.0, 0.001, 0.0],
                    'seed': 8},
    'plant_overrides': {'ixx': 0.011},
    'controllers': ['flmpc', 'lmpc'],
}


def _write(tmp_path, document, name='scenario.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(document))
    return path


def _load(tmp_path, document):
    return load_scenario(_write(tmp_path, document))


def test_valid_document_round_trips(tmp_path):
    scenario = _load(tmp_path, VALID)
    assert scenario.name == 'demo-1'
    assert scenario.description == 'a test scenario'
    assert scenario.duration_s == 4.0
    assert scenario.plant_rate_hz == 2000.0
    assert scenario.initial_state == (0.1, -0.2, 0.3, 0.0, 0.5, -0.5)
    assert scenario.noise.angle_std_rad == (0.01, 0.02, 0.03)
    assert scenario.noise.rate_std_rad_s == (0.0, 0.1, 0.0)
    assert scenario.noise.seed == 7
    assert scenario.disturbance.torque_nm == (0.01, 0.0, -0.02)
    assert scenario.disturbance.torque_std_nm == (0.0, 0.001, 0.0)
    assert scenario.disturbance.seed == 8
    assert dict(scenario.plant_overrides) == {'ixx': 0.011}
    assert scenario.controllers == ('flmpc', 'lmpc')
    assert str(tmp_path) in scenario.source


def test_scenario_is_frozen(tmp_path):
    scenario = _load(tmp_path, VALID)
    with pytest.raises(AttributeError):
        scenario.duration_s = 1.0
    with pytest.raises(TypeError):
        scenario.plant_overrides['ixx'] = 1.0


def test_optional_fields_default(tmp_path):
    document = {key: VALID[key] for key in
                ('name', 'duration_s', 'initial_state', 'reference', 'controllers')}
    document['reference'] = {}
    scenario = _load(tmp_path, document)
    assert scenario.plant_rate_hz == 1000.0
    assert scenario.description == ''
    assert scenario.noise.angle_std_rad == (0.0, 0.0, 0.0)
    assert scenario.disturbance.torque_nm == (0.0, 0.0, 0.0)
    assert dict(scenario.plant_overrides) == {}
    assert not scenario.make_noise().active
    assert not scenario.make_disturbance().active
    # A missing axis is a constant 0.
    np.testing.assert_array_equal(scenario.reference_at(np.linspace(0, 4, 9)),
                                  np.zeros((9, 3)))


def _hand_step(t, value, time_s, initial):
    return value if t >= time_s else initial


def _hand_steps(t, times, values, initial):
    level = initial
    for time_s, value in zip(times, values):
        if t >= time_s:
            level = value
    return level


def _hand_sine(t, amplitude, frequency_hz, phase_rad, offset):
    return offset + amplitude * math.sin(2.0 * math.pi * frequency_hz * t + phase_rad)


def test_references_match_hand_formulas(tmp_path):
    scenario = _load(tmp_path, VALID)
    roll, pitch, yaw = (VALID['reference'][axis] for axis in AXES)
    times = np.concatenate((np.linspace(-0.5, 4.0, 451), [0.5, 2.5, 3.0]))
    expected = np.array([
        [_hand_step(t, roll['value'], roll['time_s'], roll['initial']),
         _hand_sine(t, pitch['amplitude'], pitch['frequency_hz'], pitch['phase_rad'],
                    pitch['offset']),
         _hand_steps(t, yaw['times_s'], yaw['values'], yaw['initial'])] for t in times])
    np.testing.assert_allclose(scenario.reference_at(times), expected, rtol=0, atol=1e-15)
    for t, row in zip(times, expected):
        np.testing.assert_allclose(scenario.reference_at(float(t)), row, rtol=0, atol=1e-15)


def test_reference_at_shapes(tmp_path):
    scenario = _load(tmp_path, VALID)
    assert scenario.reference_at(1.0).shape == (3,)
    assert scenario.reference_at(np.zeros(5)).shape == (5, 3)
    assert scenario.reference_at(np.zeros((2, 4))).shape == (2, 4, 3)


def test_constant_reference(tmp_path):
    document = copy.deepcopy(VALID)
    document['reference'] = {'yaw': {'type': 'constant', 'value': -0.7}}
    scenario = _load(tmp_path, document)
    np.testing.assert_array_equal(scenario.reference_at(np.array([0.0, 1.0, 9.0]))[:, 2],
                                  [-0.7, -0.7, -0.7])
    assert scenario.reference_changes('yaw') == []


def test_step_holds_from_its_time_on(tmp_path):
    """At exactly time_s the new value already holds (the format says 'from t on')."""
    scenario = _load(tmp_path, VALID)
    assert scenario.reference_at(0.5)[0] == 0.2
    assert scenario.reference_at(np.nextafter(0.5, 0.0))[0] == -0.1


def test_reference_changes(tmp_path):
    scenario = _load(tmp_path, VALID)
    assert scenario.reference_changes('roll') == [(0.5, -0.1, 0.2)]
    assert scenario.reference_changes(0) == [(0.5, -0.1, 0.2)]
    assert scenario.reference_changes('pitch') == []
    # The repeated 0.0 at 3.0 s changes nothing, so it is not a change.
    assert scenario.reference_changes('yaw') == [(0.0, 0.4, 1.0), (2.5, 1.0, 0.0)]
    with pytest.raises(ValueError, match='axis'):
        scenario.reference_changes('heave')


def test_step_to_same_value_is_not_a_change(tmp_path):
    document = copy.deepcopy(VALID)
    document['reference']['roll'] = {'type': 'step', 'value': 0.0, 'time_s': 1.0}
    assert _load(tmp_path, document).reference_changes('roll') == []


def test_layers_follow_scenario(tmp_path):
    scenario = _load(tmp_path, VALID)
    noise = scenario.make_noise()
    np.testing.assert_array_equal(noise.std, [0.01, 0.02, 0.03, 0.0, 0.1, 0.0])
    assert noise.active
    disturbance = scenario.make_disturbance()
    np.testing.assert_array_equal(disturbance.constant, [0.01, 0.0, -0.02])
    np.testing.assert_array_equal(disturbance.std, [0.0, 0.001, 0.0])


def _set(path, value):
    """Return a mutation that sets document[path...] = value."""
    def mutate(document):
        target = document
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
    return mutate


def _delete(path):
    def mutate(document):
        target = document
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]
    return mutate


MALFORMED = [
    (_delete(['name']), 'name'),
    (_delete(['duration_s']), 'duration_s'),
    (_delete(['initial_state']), 'initial_state'),
    (_delete(['reference']), 'reference'),
    (_delete(['controllers']), 'controllers'),
    (_set(['durations'], 3.0), 'durations'),
    (_set(['name'], 'bad/name'), 'name'),
    (_set(['name'], 12), 'name'),
    (_set(['description'], 3), 'description'),
    (_set(['duration_s'], 'five'), 'duration_s'),
    (_set(['duration_s'], '1e-3'), 'duration_s'),
    (_set(['duration_s'], -1.0), 'duration_s'),
    (_set(['duration_s'], 0.0), 'duration_s'),
    (_set(['duration_s'], float('nan')), 'duration_s'),
    (_set(['duration_s'], True), 'duration_s'),
    (_set(['plant_rate_hz'], 0), 'plant_rate_hz'),
    (_set(['plant_rate_hz'], float('inf')), 'plant_rate_hz'),
    (_set(['initial_state'], [0.0] * 5), 'initial_state'),
    (_set(['initial_state'], 0.0), 'initial_state'),
    (_set(['initial_state'], [0, 0, float('inf'), 0, 0, 0]), 'initial_state[2]'),
    (_set(['reference'], [1, 2, 3]), 'reference'),
    (_set(['reference', 'heave'], {'type': 'constant', 'value': 0}), 'reference.heave'),
    (_set(['reference', 'roll'], 0.2), 'reference.roll'),
    (_set(['reference', 'roll', 'type'], 'ramp'), 'reference.roll.type'),
    (_delete(['reference', 'roll', 'type']), 'reference.roll.type'),
    (_delete(['reference', 'roll', 'value']), 'reference.roll.value'),
    (_set(['reference', 'roll', 'value'], 'high'), 'reference.roll.value'),
    (_set(['reference', 'roll', 'time_s'], -0.5), 'reference.roll.time_s'),
    (_set(['reference', 'roll', 'amplitude'], 1.0), 'reference.roll.amplitude'),
    (_set(['reference', 'pitch', 'frequency_hz'], -0.2), 'reference.pitch.frequency_hz'),
    (_set(['reference', 'pitch', 'phase_rad'], float('nan')), 'reference.pitch.phase_rad'),
    (_delete(['reference', 'pitch', 'amplitude']), 'reference.pitch.amplitude'),
    (_set(['reference', 'yaw', 'values'], [1.0, 0.0]), 'reference.yaw.values'),
    (_set(['reference', 'yaw', 'times_s'], [0.0, 3.0, 2.5]), 'reference.yaw.times_s'),
    (_set(['reference', 'yaw', 'times_s'], [0.0, 0.0, 2.5]), 'reference.yaw.times_s'),
    (_set(['reference', 'yaw', 'times_s'], 2.5), 'reference.yaw.times_s'),
    (_set(['reference', 'yaw', 'values'], [1.0, None, 0.0]), 'reference.yaw.values[1]'),
    (_set(['noise'], [0.01]), 'noise'),
    (_set(['noise', 'angle_std_rad'], [0.01, -0.01, 0.01]), 'noise.angle_std_rad[1]'),
    (_set(['noise', 'angle_std_rad'], [0.01, 0.01]), 'noise.angle_std_rad'),
    (_set(['noise', 'rate_std_rad_s'], [0, 0, float('nan')]), 'noise.rate_std_rad_s[2]'),
    (_set(['noise', 'seed'], -1), 'noise.seed'),
    (_set(['noise', 'seed'], 1.5), 'noise.seed'),
    (_set(['noise', 'sigma'], 0.1), 'noise.sigma'),
    (_set(['disturbance', 'torque_std_nm'], [0, -1, 0]), 'disturbance.torque_std_nm[1]'),
    (_set(['disturbance', 'torque_nm'], [0, float('inf'), 0]), 'disturbance.torque_nm[1]'),
    (_set(['disturbance', 'force_n'], [0, 0, 0]), 'disturbance.force_n'),
    (_set(['plant_overrides', 'ixz'], 0.01), 'plant_overrides.ixz'),
    (_set(['plant_overrides', 'ixx'], -0.01), 'plant_overrides.ixx'),
    (_set(['plant_overrides', 'ixx'], 'big'), 'plant_overrides.ixx'),
    (_set(['plant_overrides'], [0.01]), 'plant_overrides'),
    (_set(['controllers'], ['flmpc', 'pid']), 'controllers[1]'),
    (_set(['controllers'], []), 'controllers'),
    (_set(['controllers'], 'flmpc'), 'controllers'),
    (_set(['controllers'], ['flmpc', 'flmpc']), 'controllers'),
]


@pytest.mark.parametrize('mutate, field', MALFORMED, ids=[f for _, f in MALFORMED])
def test_malformed_scenario_names_file_and_field(tmp_path, mutate, field):
    document = copy.deepcopy(VALID)
    mutate(document)
    path = _write(tmp_path, document, 'broken_case.yaml')
    with pytest.raises(ValueError) as caught:
        load_scenario(path)
    message = str(caught.value)
    assert str(path) in message
    assert f'{field}:' in message


def test_not_a_mapping(tmp_path):
    path = tmp_path / 'list.yaml'
    path.write_text('- 1\n- 2\n')
    with pytest.raises(ValueError, match='list.yaml.*mapping'):
        load_scenario(path)


def test_garbled_yaml(tmp_path):
    path = tmp_path / 'garbled.yaml'
    path.write_text('name: [unclosed\nduration_s: {\n')
    with pytest.raises(ValueError, match='garbled.yaml.*YAML'):
        load_scenario(path)


def test_unreadable_files(tmp_path):
    missing = tmp_path / 'missing.yaml'
    with pytest.raises(ValueError, match='missing.yaml'):
        load_scenario(missing)
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe\x00\x81name')
    with pytest.raises(ValueError, match='binary.yaml'):
        load_scenario(binary)


def test_parse_scenario_names_its_source():
    document = copy.deepcopy(VALID)
    document['duration_s'] = -2.0
    with pytest.raises(ValueError, match='<built in test>: duration_s'):
        parse_scenario(document, '<built in test>')


def test_builtin_scenario_path():
    path = builtin_scenario_path(2)
    assert path.name == 'case2.yaml'
    assert path.parent.name == 'scenarios'
    assert builtin_scenario_path('3') == builtin_scenario_path(3)


@pytest.mark.parametrize('case', [1, 2, 3])
def test_shipped_cases_load(case):
    scenario = load_scenario(builtin_scenario_path(case))
    assert scenario.name == f'case{case}'
    assert scenario.controllers == TORQUE_CONTROLLER_NAMES
    assert scenario.initial_state == (0.0,) * 6
    assert scenario.plant_rate_hz >= 1000.0
    assert scenario.description


def test_case1_matches_paper():
    scenario = load_scenario(builtin_scenario_path(1))
    t = np.linspace(0.0, scenario.duration_s, 10001)
    reference = scenario.reference_at(t)
    np.testing.assert_allclose(reference[:, 0], 0.5 * np.sin(2 * np.pi * 0.2 * t), atol=1e-15)
    np.testing.assert_array_equal(reference[:, 1], np.full_like(t, 0.2))
    np.testing.assert_array_equal(reference[:, 2], np.zeros_like(t))
    # The chosen sine frequency keeps the reference's rate inside the 1.5 rad/s bound.
    peak_rate = np.max(np.abs(np.gradient(reference[:, 0], t)))
    assert peak_rate == pytest.approx(0.5 * 2 * np.pi * 0.2, rel=1e-3)
    assert peak_rate < 1.5
    assert scenario.duration_s == 10.0


def test_case2_matches_paper():
    scenario = load_scenario(builtin_scenario_path(2))
    np.testing.assert_array_equal(scenario.reference_at(0.0), [0.2, 0.8, 1.3])
    assert [scenario.reference_changes(a) for a in AXES] == [
        [(0.0, 0.0, 0.2)], [(0.0, 0.0, 0.8)], [(0.0, 0.0, 1.3)]]
    assert not scenario.make_noise().active


def test_case3_matches_paper():
    scenario = load_scenario(builtin_scenario_path(3))
    change_times = [scenario.reference_changes(a)[-1][0] for a in AXES]
    assert change_times == sorted(change_times)
    assert change_times[-1] < scenario.duration_s / 2   # second half is a steady hold
    for axis in AXES:
        assert scenario.reference_changes(axis)[-1][1:] == (0.0, 1.0)
    assert scenario.noise.angle_std_rad == (0.01, 0.01, 0.01)
    assert scenario.noise.rate_std_rad_s == (0.0, 0.0, 0.0)
    assert not scenario.make_disturbance().active


def test_resolve_scenario_names_files_and_errors(tmp_path):
    """A path wins, then a shipped name ('case2' or '2'); anything else names the value."""
    from flmpc_ros.sim.scenario import resolve_scenario
    assert resolve_scenario('case2') == builtin_scenario_path(2)
    assert resolve_scenario('2') == builtin_scenario_path(2)
    own = tmp_path / 'mine.yaml'
    own.write_text('x: 1\n')
    assert resolve_scenario(str(own)) == own
    with pytest.raises(ValueError, match="'nope'"):
        resolve_scenario('nope')
    with pytest.raises(ValueError, match='empty'):
        resolve_scenario('  ')
