"""Tests of the flmpc-reproduce command line (flmpc_ros.sim.reproduce.main)."""

import json

from flmpc_ros.sim.metrics import AXES, METRIC_KEYS
from flmpc_ros.sim.reproduce import CSV_COLUMNS, main
from flmpc_ros.sim.scenario import builtin_scenario_path
import numpy as np
import pytest
import yaml

PER_AXIS = ('settling_time_s', 'rise_time_s', 'overshoot_pct', 'rms_error_rad',
            'peak_error_last_half_rad')


@pytest.fixture(scope='module')
def case2_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('reproduce')
    code = main(['--case', '2', '--controllers', 'flmpc', '--out', str(out)])
    return code, out


def test_case2_writes_every_output(case2_run, capsys):
    code, out = case2_run
    assert code == 0
    for name in ('metrics.json', 'table2.md', 'case2_flmpc.csv', 'case2.png'):
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0, name


def test_metrics_json_schema(case2_run):
    _, out = case2_run
    metrics = json.loads((out / 'metrics.json').read_text())
    assert list(metrics) == ['case2']
    assert list(metrics['case2']) == ['flmpc']
    run = metrics['case2']['flmpc']
    assert tuple(run) == METRIC_KEYS
    for key in PER_AXIS:
        assert tuple(run[key]) == AXES
        assert all(v is None or isinstance(v, float) for v in run[key].values())
    for key in ('max_abs_torque_nm', 'max_abs_rate_rad_s'):
        assert len(run[key]) == 3 and all(isinstance(v, float) for v in run[key])
    assert isinstance(run['constraint_violations'], int)
    assert isinstance(run['solver_failures'], int)
    assert tuple(run['step_time_ms']) == ('mean', 'median', 'p99', 'max')
    # Case 2 steps every axis, so every step metric is defined (all settle in 5 s).
    assert all(v is not None for v in run['settling_time_s'].values())


def test_csv_trace(case2_run):
    _, out = case2_run
    path = out / 'case2_flmpc.csv'
    assert path.read_text().splitlines()[0] == ','.join(CSV_COLUMNS)
    table = np.loadtxt(path, delimiter=',', skiprows=1)
    assert table.shape == (5001, len(CSV_COLUMNS))            # 5 s at 1 kHz, both ends
    np.testing.assert_allclose(table[:, 0], np.arange(5001) * 1e-3, atol=1e-9)
    np.testing.assert_allclose(table[-1, 1:4], [0.2, 0.8, 1.3])   # the case 2 reference


def test_table2_quotes_paper_and_this_run(case2_run):
    _, out = case2_run
    text = (out / 'table2.md').read_text()
    assert '0.83 / 0.95 / 2.07' in text and '47.59' in text       # the paper's rows
    assert 'i5-9400F' in text
    assert 'this project' in text and '| FLMPC |' in text
    assert 'this project (Python/DAQP' in text and 'OSQP' not in text  # the shipped solver


def test_malformed_scenario_exits_2(tmp_path, capsys):
    broken = tmp_path / 'broken.yaml'
    document = yaml.safe_load(builtin_scenario_path(2).read_text())
    document['duration_s'] = -1.0
    broken.write_text(yaml.safe_dump(document))
    code = main(['--scenario', str(broken), '--out', str(tmp_path / 'out')])
    err = capsys.readouterr().err
    assert code == 2
    assert 'broken.yaml' in err and 'duration_s' in err
    assert 'Traceback' not in err
    assert not (tmp_path / 'out').exists()


def test_garbled_scenario_exits_2(tmp_path, capsys):
    garbled = tmp_path / 'garbled.yaml'
    garbled.write_text('name: [oops\n')
    assert main(['--scenario', str(garbled), '--out', str(tmp_path / 'out')]) == 2
    assert 'garbled.yaml' in capsys.readouterr().err


def test_unknown_controller_exits_2(tmp_path, capsys):
    code = main(['--case', '2', '--controllers', 'pid', '--out', str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "'pid'" in err and 'Traceback' not in err


def test_missing_case_exits_2(tmp_path, capsys):
    assert main(['--case', '99', '--out', str(tmp_path)]) == 2
    assert 'case99.yaml' in capsys.readouterr().err


def test_bad_option_and_help(capsys):
    assert main(['--no-such-option']) == 2
    assert main(['--help']) == 0
    assert '--scenario' in capsys.readouterr().out


def test_custom_scenario_without_plots(tmp_path, capsys):
    scenario = tmp_path / 'tiny.yaml'
    scenario.write_text(yaml.safe_dump({
        'name': 'tiny', 'duration_s': 0.3, 'initial_state': [0.0] * 6,
        'reference': {'roll': {'type': 'step', 'value': 0.1, 'time_s': 0.0}},
        'noise': {'angle_std_rad': [0.01, 0.01, 0.01], 'seed': 4},
        'controllers': ['cascaded', 'flmpc']}))
    out = tmp_path / 'out'
    assert main(['--scenario', str(scenario), '--out', str(out), '--no-plots']) == 0
    captured = capsys.readouterr()
    assert '[1/2] tiny / cascaded' in captured.err and '[2/2] tiny / flmpc' in captured.err
    assert 'tiny' in captured.out and 'cascaded' in captured.out
    assert sorted(p.name for p in out.iterdir()) == [
        'metrics.json', 'tiny_cascaded.csv', 'tiny_flmpc.csv']
    assert list(json.loads((out / 'metrics.json').read_text())['tiny']) == ['cascaded',
                                                                            'flmpc']
