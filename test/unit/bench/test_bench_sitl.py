"""Tests of the pure parts of flmpc-bench sitl: its wiring overrides, phases and metrics."""

import math

from flmpc_ros.bench import sitl
from flmpc_ros.ros import topics
import numpy as np
import pytest


def test_yaw_step_crosses_pi_the_short_way():
    stepped = sitl.wrapped_yaw_step(sitl.CASE2_SETPOINT)
    assert stepped[:2] == sitl.CASE2_SETPOINT[:2]
    assert stepped[2] == pytest.approx(0.5 + 2.9 - 2.0 * math.pi)  # -2.883, past -pi
    # the short way from 0.5 to it is +2.9 rad, through +-pi
    short = (stepped[2] - 0.5 + math.pi) % (2.0 * math.pi) - math.pi
    assert short == pytest.approx(2.9)


def test_node_specs_put_the_cell_on_the_sitl_wiring():
    cell = sitl.Cell('tau30', 50.0, 25.0, 'udp')
    controller, bridge = sitl.node_specs('flmpc_rate', cell, 'udpin:127.0.0.1:5555', 'rates')
    assert controller.overrides['controller_type'] == 'flmpc_rate'
    assert controller.overrides['rate_loop_tau_s'] == pytest.approx([0.03] * 3)
    # the link's latency is the bridge's measurement, passed on by the node: no stand-in
    assert 'link_delay_s' not in controller.overrides
    assert controller.overrides['delay_compensation'] is True
    assert controller.overrides['loop_mode'] == 'timer'
    assert (topics.STATE_IMU, topics.AUTOPILOT_IMU) in controller.remappings
    assert bridge.overrides['connection'] == 'udpin:127.0.0.1:5555'
    assert bridge.overrides['autopilot'] == 'px4' and bridge.overrides['mask_mode'] == 'rates'
    assert bridge.overrides['telemetry_rate_hz'] == 25.0
    assert bridge.overrides['rate_hz'] == pytest.approx(100.0)  # 1 / ts
    old, bridge = sitl.node_specs('flmpc', sitl.Cell('ideal', 0.0, 50.0, 'tcp'), 'tcp:x:1',
                                  'attitude_rates')
    assert 'rate_loop_tau_s' not in old.overrides and bridge.overrides['autopilot'] == 'ardupilot'
    assert old.overrides['controller_type'] == 'flmpc'
    assert old.overrides['delay_compensation'] is False  # the torque model is not the plant


def test_px4_like_cell_flies_the_identified_model_against_a_px4_like_peer():
    """px4y0.3: the peer's PX4-like loop (yaw 0.3 s, 30 ms motors); flmpc_rate its fit."""
    cell = sitl.Cell('px4y0.3', 30.0, 50.0, 'udp')
    controller, _ = sitl.node_specs('flmpc_rate', cell, 'udpin:127.0.0.1:5555', 'rates')
    overrides = controller.overrides
    assert len(overrides['rate_loop_tau2_s']) == 3 and len(overrides['rate_loop_delay_s']) == 3
    from flmpc_ros.core.rate_loop import RateLoopModel
    t63 = RateLoopModel(overrides['rate_loop_tau_s'], overrides['rate_loop_tau2_s'],
                        overrides['rate_loop_delay_s']).time_to_63()
    # the PX4-like loop's measured 63 % times (test/unit/sim/test_autopilot_vehicle.py)
    np.testing.assert_allclose(t63, [0.08, 0.08, 0.3], rtol=0.15)
    command = sitl.peer_command(sitl.find_peer(), cell, 4242, '/tmp/x.npz')
    options = dict(zip(command[2::2], command[3::2]))
    assert options['--rate-loop'] == 'px4_like' and options['--yaw-time-s'] == '0.3'
    assert options['--motor-ms'] == '30.0'


def test_a_controller_file_is_flown_as_it_is():
    """--controller-params: the file goes to the controller as launch would give it, no fit."""
    cell = sitl.Cell('px4y0.3', 30.0, 50.0, 'udp')
    controller, _ = sitl.node_specs('flmpc_rate', cell, 'udpin:127.0.0.1:5555', 'rates',
                                    controller_params='rate_loop_px4_default.yaml')
    assert controller.parameter_files[0] == 'rate_loop_px4_default.yaml'
    for key in ('rate_loop_tau_s', 'rate_loop_tau2_s', 'rate_loop_delay_s', 'rate_margin',
                'rate_loop_uncertainty'):
        assert key not in controller.overrides, key
    plain, _ = sitl.node_specs('flmpc_rate', cell, 'udpin:127.0.0.1:5555', 'rates')
    assert plain.parameter_files[0] == 'flmpc.yaml' and 'rate_loop_tau_s' in plain.overrides


def test_phases_behind_a_px4_like_loop_last_as_long_as_the_in_process_runs():
    """The socket bench gives a loop the time the in-process bench gives it (one rule)."""
    from flmpc_ros.bench import autopilot
    assert sitl.phase_seconds(sitl.Cell('tau30', 0.0, 50.0, 'udp')) == (4.0, 5.0)
    for loop, yaw_time_s in (('px4y0.1', 0.1), ('px4y0.3', 0.3), ('px4y0.6', 0.6)):
        in_process = autopilot.cell_duration(autopilot.Cell(
            'px4_like', 0.0, 0.0, 50.0, 'case2', yaw_time_s, 0.03))
        assert sitl.phase_seconds(sitl.Cell(loop, 0.0, 50.0, 'udp')) == (in_process,) * 2
    assert sitl.phase_seconds(sitl.Cell('px4y0.6', 0.0, 50.0, 'udp')) == (16.0, 16.0)
    assert sitl.phase_seconds(sitl.Cell('px4y0.3', 0.0, 50.0, 'udp'), quick=True) == (2.5, 3.5)


def test_peer_command_carries_the_cell():
    command = sitl.peer_command(sitl.find_peer(), sitl.Cell('tau60', 20.0, 250.0, 'tcp'), 4242,
                                '/tmp/x.npz', seed=3)
    options = dict(zip(command[2::2], command[3::2]))
    assert options == {'--autopilot': 'ardupilot', '--transport': 'tcp', '--port': '4242',
                       '--rate-loop': 'first_order', '--tau-ms': '60.0',
                       '--telemetry-hz': '250.0', '--latency-ms': '20.0',
                       '--jitter-ms': '10.0', '--loss': '0.0', '--seed': '3',
                       '--record': '/tmp/x.npz'}


def test_phase_metrics_of_a_first_order_response():
    """Settling of e^(-t/T) to 2 % is T ln 50; an axis whose reference holds has no step."""
    lag = 0.2
    t = np.arange(0.0, 9.0, 0.001)
    t0, t1 = 1.0, 5.0
    yaw_step = sitl.wrapped_yaw_step(sitl.CASE2_SETPOINT)
    state = np.zeros((t.size, 6))
    first = (t >= t0) & (t < t1)
    progress = 1.0 - np.exp(-(t[first] - t0) / lag)
    state[first, 0:3] = np.outer(progress, sitl.CASE2_SETPOINT)
    second = t >= t1
    state[second, 0:2] = sitl.CASE2_SETPOINT[0:2]
    state[second, 2] = 0.5 + 2.9 * (1.0 - np.exp(-(t[second] - t1) / lag))  # through pi
    state[:, 3:6] = np.gradient(state[:, 0:3], t, axis=0)
    flight = {'t': t, 'state': state,
              'phases': [(t0, sitl.CASE2_SETPOINT, 3.9), (t1, yaw_step, 3.9)]}
    case2 = sitl.measure_phase(flight, 0, np.full(3, 1.5))
    for axis in ('roll', 'pitch', 'yaw'):
        assert case2['settling_s'][axis] == pytest.approx(lag * math.log(50.0), abs=2e-3)
        assert case2['overshoot_pct'][axis] == pytest.approx(0.0, abs=1e-9)
    assert case2['max_rate_ratio'] == pytest.approx(0.5 / lag / 1.5, rel=1e-2)
    assert case2['converged'] and not case2['diverged']
    yaw = sitl.measure_phase(flight, 1, np.full(3, 1.5))
    assert yaw['settling_s']['roll'] is None and yaw['settling_s']['pitch'] is None
    assert yaw['settling_s']['yaw'] == pytest.approx(lag * math.log(50.0), abs=2e-3)
    assert yaw['converged']
    assert yaw['max_rate_ratio'] == pytest.approx(2.9 / lag / 1.5, rel=1e-2)
