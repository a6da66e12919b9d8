"""The mismatch family, plant changes mid-run, and FLMPC's bounds with the estimator on."""

import json

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.controllers.base import StepInfo
from flmpc_ros.sim.metrics import compute_metrics
from flmpc_ros.sim.reproduce import main as reproduce_main
from flmpc_ros.sim.scenario import (
    builtin_scenario_path, expand_family, load_scenario, parse_scenario, PlantChange,
    PlantSchedule)
from flmpc_ros.sim.simulation import run_closed_loop
import numpy as np
import pytest
import yaml

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()
TS = SETTINGS['ts']
FAMILY = load_scenario(builtin_scenario_path('mismatch_family'))


def family_run(variant, scale):
    """Return the family's run of this variant and scale."""
    for name, run_scale, run in expand_family(FAMILY, QUAD):
        if name == variant and run_scale == scale:
            return run
    raise KeyError((variant, scale))


def violations(scenario, estimator, kind='flmpc'):
    settings = SETTINGS.updated({'controller_type': kind, 'estimator': estimator})
    trace = run_closed_loop(scenario, make_controller(kind, settings, QUAD), QUAD, TS)
    metrics = compute_metrics(trace, scenario, SETTINGS['torque_max'], SETTINGS['rate_max'])
    return metrics['constraint_violations'], trace, metrics


def test_family_expands_to_every_variant_and_scale_from_the_nominal_inertia():
    runs = expand_family(FAMILY, QUAD)
    scales = FAMILY.family.scales
    assert len(runs) == 2 * len(scales) and len({run.name for _, _, run in runs}) == len(runs)
    for variant, scale, run in runs:
        for axis in ('ixx', 'iyy', 'izz'):
            assert run.plant_overrides[axis] == pytest.approx(getattr(QUAD, axis) * scale)
        noisy = variant == 'disturbed'
        assert any(run.disturbance.torque_nm) == noisy and any(run.noise.rate_std_rad_s) == noisy


def test_plant_schedule_applies_each_change_once_relative_to_the_start():
    start = QUAD.replace(ixx=0.012)
    schedule = PlantSchedule(start, [PlantChange(2.0, {'ixx': 1.5}),
                                     PlantChange(1.0, {'iyy': 2.0})])
    assert schedule.due(0.5) is None
    assert schedule.due(1.0).iyy == pytest.approx(2 * QUAD.iyy)
    assert schedule.due(1.5) is None
    changed = schedule.due(2.5)
    # scaled from the inertia at t = 0, and the earlier change no longer holds
    assert changed.ixx == pytest.approx(0.018) and changed.iyy == QUAD.iyy
    schedule.reset()
    assert schedule.params == start


def test_plant_changes_are_validated():
    document = yaml.safe_load(builtin_scenario_path('payload').read_text())
    document['plant_changes'] = [{'time_s': 1.0, 'inertia_scale': {'mass': 2.0}}]
    with pytest.raises(ValueError, match='plant_changes'):
        parse_scenario(document)
    document['plant_changes'] = [{'time_s': 1.0, 'inertia_scale': {'ixx': -1.0}}]
    with pytest.raises(ValueError, match='must be > 0'):
        parse_scenario(document)


class ConstantTorque:
    """A controller that always gives the same torque."""

    name = 'constant'
    failures = 0

    def __init__(self, torque):
        self.torque = np.asarray(torque, dtype=float)

    def reset(self):
        pass

    def step(self, state, reference):
        return self.torque.copy(), StepInfo()


def test_a_plant_change_mid_run_changes_the_dynamics_from_then_on():
    scenario = parse_scenario({
        'name': 'change', 'duration_s': 0.5, 'initial_state': [0.0] * 6,
        'reference': {}, 'controllers': ['flmpc'],
        'plant_changes': [{'time_s': 0.2, 'inertia_scale': {'ixx': 1.4}}]})
    torque = 0.01
    trace = run_closed_loop(scenario, ConstantTorque([torque, 0.0, 0.0]), QUAD, TS)
    # roll alone: no coupling, so p(t) = U t / Ix, then a slope U / (1.4 Ix) (analytic)
    t = trace.t
    expected = np.where(t <= 0.2, torque * t / QUAD.ixx,
                        torque * 0.2 / QUAD.ixx + torque * (t - 0.2) / (1.4 * QUAD.ixx))
    np.testing.assert_allclose(trace.state[:, 3], expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(trace.plant_inertia[-1], [1.4 * QUAD.ixx, QUAD.iyy, QUAD.izz])
    np.testing.assert_allclose(trace.plant_inertia[0], QUAD.inertia)


@pytest.mark.parametrize('variant, scale', [('clean', 0.7), ('clean', 1.3), ('disturbed', 0.7),
                                            ('disturbed', 1.3)])
def test_estimator_keeps_the_rate_bounds_where_the_paper_flmpc_overshoots(variant, scale):
    run = family_run(variant, scale)
    paper, _, _ = violations(run, 'none')
    estimated, trace, metrics = violations(run, 'rls')
    assert paper > 0
    assert estimated == 0
    assert np.max(np.abs(trace.state[:, 3:6]) / SETTINGS['rate_max']) <= 1.01
    # and it settles as the same controller does on the nominal plant (within 10 %)
    _, _, nominal = violations(family_run(variant, 1.0), 'rls')
    for axis, value in metrics['settling_time_s'].items():
        assert value <= 1.10 * nominal['settling_time_s'][axis]


def test_the_issue_mismatch_case_keeps_its_bounds_with_the_estimator():
    scenario = load_scenario(builtin_scenario_path('case2_mismatch'))  # Ix, Iy +30 %, Iz -20 %
    assert violations(scenario, 'none')[0] > 0
    assert violations(scenario, 'rls')[0] == 0


def test_payload_change_is_learnt_within_a_second_and_keeps_the_bounds():
    scenario = load_scenario(builtin_scenario_path('payload'))
    change = scenario.plant_changes[0].time_s
    assert violations(scenario, 'none')[0] > 0
    count, trace, _ = violations(scenario, 'rls')
    assert count == 0
    error = np.max(np.abs(trace.estimated_inertia / trace.plant_inertia - 1.0), axis=1)
    late = trace.t_control >= change + 1.0
    assert np.all(error[late] < 0.05)
    assert np.max(error[trace.t_control < change]) < 0.05  # learnt before the change too


def test_reproduce_family_writes_the_table_json_and_plot(tmp_path):
    document = yaml.safe_load(builtin_scenario_path('mismatch_family').read_text())
    document['duration_s'] = 0.6
    document['family']['scales'] = [0.7, 1.0]
    del document['family']['variants']['disturbed']
    source = tmp_path / 'small_family.yaml'
    source.write_text(yaml.safe_dump(document))
    out = tmp_path / 'out'
    code = reproduce_main(['--family', str(source), '--controllers', 'flmpc', 'flmpc_rls',
                           '--out', str(out)])
    assert code == 0
    rows = json.loads((out / 'family.json').read_text())
    assert {(row['controller'], row['scale']) for row in rows} == {
        ('flmpc', 0.7), ('flmpc', 1.0), ('flmpc_rls', 0.7), ('flmpc_rls', 1.0)}
    by_key = {(row['controller'], row['scale']): row for row in rows}
    assert by_key[('flmpc', 0.7)]['violations'] > 0
    assert by_key[('flmpc_rls', 0.7)]['violations'] == 0
    assert '| flmpc_rls | clean |' in (out / 'family.md').read_text()
    assert (out / 'family.png').stat().st_size > 0
    assert reproduce_main(['--family', str(source), '--controllers', 'nope',
                           '--out', str(out)]) == 2


def test_sim_node_changes_the_plant_inertia_mid_run_and_back_on_reset():
    rclpy = pytest.importorskip('rclpy')
    from rclpy.parameter import Parameter
    from sim_node.sim_node import scenario_defaults, SimNode
    payload = load_scenario(builtin_scenario_path('payload'))
    defaults = scenario_defaults(payload)
    assert defaults['inertia_change_time_s'] == payload.plant_changes[0].time_s
    assert defaults['inertia_change_scale'] == (1.4, 1.4, 1.0)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = None
    try:
        node = SimNode(context=context, parameter_overrides=[
            Parameter('scenario', value='payload'), Parameter('lockstep', value=True)])
        torque = np.array([0.01, 0.0, 0.0])
        node._integrate(torque, 2000)  # 2 s at 1 kHz: up to the change
        assert node.plant.params.inertia.tolist() == QUAD.inertia.tolist()
        node._integrate(torque, 100)
        np.testing.assert_allclose(node.plant.params.inertia,
                                   [1.4 * QUAD.ixx, 1.4 * QUAD.iyy, QUAD.izz])
        # the same motion as the in-process runner's analytic roll rate
        expected = torque[0] * 2.0 / QUAD.ixx + torque[0] * 0.1 / (1.4 * QUAD.ixx)
        assert node.plant.time == pytest.approx(2.1)
        assert node.plant.state[3] == pytest.approx(expected, rel=1e-9)
        node._start_run()  # the reset service: back to t = 0 and the plant of t = 0
        assert node.plant.params.inertia.tolist() == QUAD.inertia.tolist()
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)
