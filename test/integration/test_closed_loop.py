"""
The closed loop over real DDS: sim_node, controller and reference as separate processes.

The independent reference is the in-process runner (flmpc-reproduce's functions): the
same controller against the same plant with no ROS in between. Over DDS in lockstep the
controller sees the state through quaternions and the setpoint through REP 103 angles,
so the trajectories agree to rounding, not bit for bit; two lockstep runs over DDS,
though, must agree bit for bit. Each test uses its own ROS_DOMAIN_ID (150-154, 159).
"""

import json
import math
import os
from pathlib import Path
import subprocess
import sys

from flmpc_ros.ros import frames
from flmpc_ros.ros import topics
from flmpc_ros.ros.node_runner import call_until_answered
from flmpc_ros.sim import reproduce
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from sensor_msgs.msg import Imu
from std_srvs.srv import Trigger
from support.ros_helpers import read_log
from support.ros_helpers import ros_environment
from support.ros_helpers import RosClient
from support.ros_helpers import start_node
from support.ros_helpers import stop

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RUN_TIMEOUT_S = 150.0
AXES = ('roll', 'pitch', 'yaw')
OTHER_SCENARIO = """\
name: other
description: "test: other steps than case 2, for a second loop beside it"
duration_s: 3.0
plant_rate_hz: 1000
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  roll: {type: step, value: -0.3, time_s: 0.0}
  pitch: {type: step, value: 0.4, time_s: 0.0}
  yaw: {type: step, value: -0.6, time_s: 0.0}
controllers: [flmpc]
"""


def closed_loop_command(out: Path, domain_id: int, *options) -> list:
    """Return the flmpc-closed-loop command line (as a module of this interpreter)."""
    return [sys.executable, '-m', 'flmpc_ros.ros.closed_loop', '--domain-id', str(domain_id),
            '--out', str(out), *options]


def run_closed_loop(out: Path, domain_id: int, *options) -> dict:
    """Run flmpc-closed-loop to the end; return its metrics and trace arrays."""
    done = subprocess.run(closed_loop_command(out, domain_id, *options), capture_output=True,
                          text=True, timeout=RUN_TIMEOUT_S, env=ros_environment(domain_id),
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout + done.stderr + _logs(out)
    return _result(out, done.stdout)


def _result(out: Path, stdout: str) -> dict:
    (scenario, runs), = json.loads((out / 'metrics.json').read_text()).items()
    (controller, metrics), = runs.items()
    trace = dict(np.load(out / f'{scenario}_{controller}.npz'))
    return {'metrics': metrics, 'trace': trace, 'stdout': stdout,
            'info': json.loads((out / 'run_info.json').read_text())}


def _logs(out: Path) -> str:
    return ''.join(f'\n--- {path.name}\n{path.read_text(errors="replace")[-2000:]}'
                   for path in sorted((out / 'logs').glob('*.log')))


def in_process(tmp_path: Path, *scenario_args) -> dict:
    """Run flmpc-reproduce's functions for FLMPC; return the run (trace and metrics)."""
    args = reproduce.build_parser().parse_args(
        [*scenario_args, '--controllers', 'flmpc', '--out', str(tmp_path), '--no-plots'])
    settings, quad, plan = reproduce.prepare(args)
    tmp_path.mkdir(parents=True, exist_ok=True)
    results, failed = reproduce.run_plan(plan, settings, quad, tmp_path, plots=False)
    assert not failed
    (runs,) = results.values()
    return runs['flmpc']


def assert_matches_in_process(closed, reference):
    """Settling within 20 % and the same trajectory at the control instants."""
    for axis in AXES:
        ours = closed['metrics']['settling_time_s'][axis]
        theirs = reference['metrics']['settling_time_s'][axis]
        assert ours is not None and theirs is not None, (axis, ours, theirs)
        assert ours == pytest.approx(theirs, rel=0.2), (axis, ours, theirs)
    # The DDS record is at the control rate: every steps_per_ts-th in-process sample.
    true_trace, state = reference['trace'], closed['trace']['state']
    stride = int(round(true_trace.plant_rate_hz * true_trace.ts))
    assert state.shape == true_trace.state[::stride].shape
    np.testing.assert_allclose(state, true_trace.state[::stride], atol=1e-6)
    assert closed['metrics']['solver_failures'] == 0
    assert closed['metrics']['constraint_violations'] == 0


@pytest.fixture(name='case2_run', scope='module')
def case2_run_fixture(tmp_path_factory):
    """Run case 2 over DDS in lockstep once for this module."""
    return run_closed_loop(tmp_path_factory.mktemp('case2_first'), 150)


def test_case2_over_dds_converges_like_in_process(case2_run, tmp_path):
    reference = in_process(tmp_path, '--case', '2')
    assert_matches_in_process(case2_run, reference)
    final = case2_run['trace']['state'][-1]
    np.testing.assert_allclose(final[0:2], [0.2, 0.8], atol=0.01)
    assert abs(final[2] - 1.3) < 0.02
    # the table is flmpc-reproduce's
    assert reproduce.summary_table({}).splitlines()[0] in case2_run['stdout']
    assert 'case2' in case2_run['stdout']
    assert case2_run['info']['mode'] == 'lockstep'


REALTIME_ATTEMPTS = 3


# serial: its settling is judged against the in-process run's in wall-clock time; beside
# the other worker a run that dropped no plant step still settled roll in 1.12 s (0.67 s
# in process), the controller starved rather than the plant
@pytest.mark.serial
def test_realtime_run_records_the_whole_scenario_and_converges(tmp_path):
    """
    Against wall time, sim_node starts t = 0 only once controller and recorder are matched.

    Before that gate, DDS discovery (seconds) ate the start of the scenario. Every run
    must record the whole scenario and converge. Settling must stay within 20 % of the
    in-process run in a run that kept real time: one where sim_node dropped plant steps
    (it fell behind the wall clock, a starved machine, counted in dropped_steps) is not
    a real-time run, and another is made, up to REALTIME_ATTEMPTS. Real-time delays may
    cost a few samples above the rate bound, so violations are not asserted here.
    """
    reference = in_process(tmp_path / 'in_process', '--case', '2')
    dropped = []
    for attempt in range(REALTIME_ATTEMPTS):
        run = run_closed_loop(tmp_path / f'rt{attempt}', 154, '--realtime')
        assert run['info']['mode'] == 'realtime'
        t = run['trace']['t']
        assert t[-1] - t[0] >= 0.95 * 5.0, (t[0], t[-1])
        final = run['trace']['state'][-1]
        np.testing.assert_allclose(final[0:3], [0.2, 0.8, 1.3], atol=0.02)
        dropped.append(run['info']['sim_node_counters']['dropped_steps'])
        if dropped[-1] == 0:
            break
    else:
        pytest.fail(f'sim_node could not keep real time in {REALTIME_ATTEMPTS} runs '
                    f'(plant steps dropped: {dropped})')
    for axis in AXES:
        ours = run['metrics']['settling_time_s'][axis]
        theirs = reference['metrics']['settling_time_s'][axis]
        assert ours is not None and ours == pytest.approx(theirs, rel=0.2), \
            (axis, ours, theirs, run['info']['controller_diagnostics'])


def test_lockstep_repeats_bit_for_bit(case2_run, tmp_path):
    second = run_closed_loop(tmp_path, 151)
    counters = [run['info']['sim_node_counters'] for run in (case2_run, second)]
    for field in ('state', 'torque', 'torque_command', 'measured', 'reference_control'):
        assert np.array_equal(case2_run['trace'][field], second['trace'][field]), \
            (field, counters)
    assert case2_run['metrics']['settling_time_s'] == second['metrics']['settling_time_s']


def test_two_namespaced_loops_on_one_domain_do_not_interfere(tmp_path):
    other = tmp_path / 'other.yaml'
    other.write_text(OTHER_SCENARIO)
    runs = {'uav1': ('--namespace', '/uav1', '--scenario', 'case2'),
            'uav2': ('--namespace', '/uav2', '--scenario', str(other))}
    processes = {name: subprocess.Popen(
        closed_loop_command(tmp_path / name, 152, *options), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=ros_environment(152),
        stdin=subprocess.DEVNULL) for name, options in runs.items()}
    outputs = {}
    try:
        for name, proc in processes.items():
            outputs[name] = proc.communicate(timeout=RUN_TIMEOUT_S)[0]
    finally:
        for proc in processes.values():
            if proc.poll() is None:
                proc.kill()
    for name, proc in processes.items():
        assert proc.returncode == 0, outputs[name] + _logs(tmp_path / name)
    assert_matches_in_process(_result(tmp_path / 'uav1', outputs['uav1']),
                              in_process(tmp_path / 'ref1', '--case', '2'))
    assert_matches_in_process(_result(tmp_path / 'uav2', outputs['uav2']),
                              in_process(tmp_path / 'ref2', '--scenario', str(other)))


def _core_state(msg: Imu) -> np.ndarray:
    o, w = msg.orientation, msg.angular_velocity
    return frames.ros_imu_to_core_state((o.x, o.y, o.z, o.w), (w.x, w.y, w.z))


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_sim_reset_service_and_bad_commands():
    """Drive a lockstep sim_node by hand: NaN and stale commands, then reset."""
    x0 = [0.1, -0.05, 0.2, 0.0, 0.0, 0.0]
    sim = start_node('sim_node', 153, params={
        'lockstep': True, 'initial_state': x0, 'lockstep_timeout_s': 0.3})
    try:
        with RosClient(153) as ros:
            states, true_states = [], []
            command_pub = ros.publisher(topics.TORQUE_COMMAND, WrenchStamped,
                                        topics.qos(topics.TORQUE_COMMAND))

            def answer(msg: Imu):
                # act as the controller: a roll torque, NaN once, after a stale one
                states.append(msg)
                command = WrenchStamped()
                command.header.stamp = msg.header.stamp
                bad = math.isclose(_stamp_s(msg), 0.05, abs_tol=1e-9)
                command.wrench.torque.x = math.nan if bad else 0.05
                stale = WrenchStamped()
                stale.header.stamp.sec = 999
                stale.wrench.torque.x = -5.0
                command_pub.publish(stale)
                command_pub.publish(command)

            ros.node.create_subscription(Imu, topics.STATE_IMU, answer,
                                         topics.qos(topics.STATE_IMU, reliable_state=True))
            ros.node.create_subscription(Imu, topics.TRUE_STATE_IMU, true_states.append,
                                         topics.qos(topics.TRUE_STATE_IMU, reliable_state=True))
            assert ros.spin_until(lambda: states and _stamp_s(states[-1]) >= 0.2, 30.0), \
                read_log(sim)
            stamps = [_stamp_s(m) for m in states]
            # one state per control period, NaN and stale commands did not stop it
            np.testing.assert_allclose(np.diff(stamps[:20]), 0.01, atol=1e-9)
            moved = _core_state(true_states[-1])
            assert moved[3] > 0.5   # p grew under the held roll torque (0.05 N*m / 0.0097)

            client = ros.node.create_client(Trigger, topics.SIM_RESET)
            assert ros.spin_until(client.service_is_ready, 10.0)
            before = len(true_states)
            # a reset is idempotent here: every one goes back to x0 at t = 0
            response = call_until_answered(
                ros.executor, lambda: client.call_async(Trigger.Request()), 10.0)
            assert response is not None and response.success, response
            assert ros.spin_until(
                lambda: any(_stamp_s(m) == 0.0 for m in true_states[before:]), 10.0)
            first = next(m for m in true_states[before:] if _stamp_s(m) == 0.0)
            np.testing.assert_allclose(_core_state(first), x0, atol=1e-12)
        assert sim.poll() is None, read_log(sim)
    finally:
        code = stop(sim)
    log = read_log(sim)
    assert code == 0, log
    assert 'ignoring torque command' in log
    assert 'plant reset to t = 0' in log


def test_max_sim_time_ends_sim_node_with_exit_code_0(tmp_path):
    """sim_node stops by itself at max_sim_time_s (real time here: no controller)."""
    sim = start_node('sim_node', 159, params={'max_sim_time_s': 0.3})
    try:
        code = sim.wait(timeout=30.0)
    finally:
        stop(sim)
    assert code == 0, read_log(sim)
    assert 'max_sim_time_s reached' in read_log(sim)


if __name__ == '__main__':
    sys.exit(pytest.main([os.path.abspath(__file__), '-v']))
