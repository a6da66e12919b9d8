"""
A tumbled vehicle through ROS, in real time: sim_node, controller and reference over DDS.

- ``flmpc-closed-loop --realtime --scenario tumble``: the plant starts spinning at
  100 rad/s (config/scenarios/tumble.yaml); the controller's recovery supervisor must
  bring it back within 0.02 rad (and 0.05 rad/s) inside the bound
  |I omega_0| / U_max + pi / omega_max + 1.5 s, and its /diagnostics must show the
  recovery (an entry, time spent in it).
- sim_node's ``torque_timeout_s``: a controller that falls silent no longer drives the
  plant; the torque goes to zero and the timeout is counted.
- A controller frozen by SIGSTOP for 0.5 s mid-flight (bringing the vehicle back from an
  offset, at full torque): once resumed it brings the vehicle back within 0.02 rad (and
  0.05 rad/s) inside the bound from the rates at its resumption, with finite torques
  within their limits, and ``recovery`` in /diagnostics if the rates left the entry region.

Each test uses its own ROS_DOMAIN_ID (81, 82, 87).
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from flmpc_ros.bench import envelope
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.ros import frames
from flmpc_ros.ros import topics
from flmpc_ros.sim.scenario import builtin_scenario_path, load_scenario
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
from sensor_msgs.msg import Imu
from support.ros_helpers import read_log
from support.ros_helpers import ros_environment
from support.ros_helpers import RosClient
from support.ros_helpers import start_node
from support.ros_helpers import stop

# serial: a real-time plant and controller, each test judged against a wall-clock bound
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.serial]

RUN_TIMEOUT_S = 150.0
TUMBLE_DOMAIN, TIMEOUT_DOMAIN, FREEZE_DOMAIN = 81, 82, 87
START_TIMEOUT_S = 90.0  # a loaded machine starts four Python processes slowly
FREEZE_S = 0.5


def test_a_vehicle_spinning_at_100_rad_s_is_brought_back_within_the_bound(tmp_path):
    out = tmp_path / 'tumble'
    command = [sys.executable, '-m', 'flmpc_ros.ros.closed_loop', '--realtime',
               '--scenario', 'tumble', '--controller', 'flmpc',
               '--domain-id', str(TUMBLE_DOMAIN), '--out', str(out), '--no-bag']
    done = subprocess.run(command, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
                          env=ros_environment(TUMBLE_DOMAIN), stdin=subprocess.DEVNULL)
    logs = ''.join(f'\n--- {path.name}\n{path.read_text(errors="replace")[-3000:]}'
                   for path in sorted((out / 'logs').glob('*.log')))
    assert done.returncode == 0, done.stdout + done.stderr + logs
    (scenario_name, runs), = json.loads((out / 'metrics.json').read_text()).items()
    trace = dict(np.load(out / f'{scenario_name}_flmpc.npz'))
    scenario = load_scenario(builtin_scenario_path('tumble'))
    bound = envelope.bound_time_s(scenario.initial_state, load_quadrotor_params(),
                                  load_controller_settings())
    t, states = trace['t'], trace['state']
    recovered_at = envelope.recovery_time(t, states, np.zeros(3))
    assert np.isfinite(recovered_at), f'not back at the end: {states[-1].tolist()}' + logs
    # the record starts when the recorder first hears sim_node: at most its t = 0
    assert recovered_at <= bound, (recovered_at, bound)
    assert np.max(np.abs(states[0, 3:6])) > 50.0  # the run did start spinning
    diagnostics = json.loads((out / 'run_info.json').read_text())['controller_diagnostics']
    assert 'recovery_entries' in diagnostics, \
        f'/diagnostics has no recovery figures: {sorted(diagnostics)}'
    figures = {key: diagnostics.get(key) for key in (
        'mode', 'recovery_entries', 'time_in_recovery_s', 'steps', 'solver_failures')}
    figures['recovered_at_s'], figures['bound_s'] = recovered_at, bound
    assert int(diagnostics['recovery_entries']) >= 1, figures
    assert float(diagnostics['time_in_recovery_s']) > 0.0, figures
    assert diagnostics['mode'] == 'flmpc', figures  # handed back by the end
    assert read_controller_log(out).count('entered recovery') == \
        int(diagnostics['recovery_entries']), 'not one warning per entry' + logs


def read_controller_log(out: Path) -> str:
    path = out / 'logs' / 'controller.log'
    return path.read_text(errors='replace') if path.exists() else ''


def _core_state(msg: Imu) -> np.ndarray:
    o, w = msg.orientation, msg.angular_velocity
    return frames.ros_imu_to_core_state((o.x, o.y, o.z, o.w), (w.x, w.y, w.z))


def test_a_silent_controller_no_longer_drives_the_plant_in_real_time():
    """A roll torque for a while, then silence: p stops growing after torque_timeout_s."""
    timeout_s = 0.1
    sim = start_node('sim_node', TIMEOUT_DOMAIN, params={
        'torque_timeout_s': timeout_s, 'realtime_wait_subscribers': 1, 'max_sim_time_s': 6.0})
    try:
        with RosClient(TIMEOUT_DOMAIN) as ros:
            received = ros.collect(topics.TRUE_STATE_IMU, Imu, topics.qos(topics.TRUE_STATE_IMU),
                                   with_time=True)
            ros.collect(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU))
            command_pub = ros.publisher(topics.TORQUE_COMMAND, WrenchStamped,
                                        topics.qos(topics.TORQUE_COMMAND))
            assert ros.spin_until(lambda: len(received) > 10, 30.0), read_log(sim)
            command = WrenchStamped()
            command.wrench.torque.x = 0.05  # FLU x = FRD x: roll
            until = time.monotonic() + 0.5
            while time.monotonic() < until:
                command_pub.publish(command)
                ros.spin_for(0.01)
            silent_from = time.monotonic()
            ros.spin_for(1.5)
        p = np.array([_core_state(msg)[3] for _, msg in received])
        times = np.array([at for at, _ in received])
        assert p[-1] > 1.0, read_log(sim)  # 0.05 N*m / 0.0097 kg m^2 over ~0.5 s: ~2.5 rad/s
        # after the timeout (and delivery slack) p holds: no torque acts any more
        settled = times > silent_from + timeout_s + 0.3
        assert np.ptp(p[settled]) < 0.05 * p[-1], read_log(sim)
        # a held torque would have added 0.05 / 0.0097 * 1.5 s = 7.7 rad/s
        assert p[-1] < p[times <= silent_from][-1] + 1.5, read_log(sim)
    finally:
        code = stop(sim)
    log = read_log(sim)
    assert code == 0, log
    assert 'applying zero torque' in log


def _controller_figures(diagnostics: list) -> dict:
    """Return the key-values of the controller's last /diagnostics status (empty if none)."""
    for msg in reversed(diagnostics):
        for status in msg.status:
            if status.name.startswith('/controller:'):
                return {kv.key: kv.value for kv in status.values}
    return {}


def test_a_controller_frozen_mid_flight_brings_the_vehicle_back_within_the_bound():
    """SIGSTOP for 0.5 s while the controller flies the vehicle back from an offset; SIGCONT."""
    settings, quad = load_controller_settings(), load_quadrotor_params()
    x0 = [0.3, -0.2, 0.1, 1.0, -1.0, 0.0]  # no yaw rate: the held yaw is the first state's
    controller = start_node('controller', FREEZE_DOMAIN, params={
        'controller_type': 'flmpc', 'loop_mode': 'timer', 'state_input': 'imu'})
    sim = None
    try:
        with RosClient(FREEZE_DOMAIN) as ros:
            received = ros.collect(topics.TRUE_STATE_IMU, Imu, topics.qos(topics.TRUE_STATE_IMU),
                                   with_time=True)
            ros.collect(topics.STATE_IMU, Imu, topics.qos(topics.STATE_IMU))
            commands = ros.collect(topics.TORQUE_COMMAND, WrenchStamped,
                                   topics.qos(topics.TORQUE_COMMAND), with_time=True)
            diagnostics = ros.collect(topics.DIAGNOSTICS, DiagnosticArray,
                                      topics.qos(topics.DIAGNOSTICS))
            # The plant waits for its state subscribers, not for this client's torque
            # subscription: started before that matched, the flight back (about a second
            # of non-zero torque) can be over before the client hears any of it.
            assert ros.wait_for_publishers(topics.TORQUE_COMMAND, START_TIMEOUT_S), \
                read_log(controller)
            sim = start_node('sim_node', FREEZE_DOMAIN, params={
                'initial_state': x0, 'realtime_wait_subscribers': 2})

            def controlling():  # a computed (non-zero) torque has arrived: mid-flight
                return any(abs(m.wrench.torque.x) + abs(m.wrench.torque.y) > 1e-3
                           for _, m in commands)

            assert ros.spin_until(controlling, START_TIMEOUT_S), \
                read_log(sim) + read_log(controller)
            ros.spin_for(0.05)
            os.killpg(controller.pid, signal.SIGSTOP)
            stopped = time.monotonic()
            try:
                ros.spin_for(FREEZE_S)
            finally:
                os.killpg(controller.pid, signal.SIGCONT)
            resumed = time.monotonic()
            ros.spin_for(0.05)
            at_resume = _core_state(next(m for at, m in received if at >= resumed - 0.01))
            bound = envelope.bound_time_s(at_resume, quad, settings)
            ros.spin_for(bound + 1.5)
            ros.spin_for(1.5)  # the diagnostics' period: a status from after the recovery
            figures = _controller_figures(diagnostics)
    finally:
        code = stop(controller)
        if sim is not None:
            stop(sim)
    logs = read_log(controller) + read_log(sim)
    assert code == 0, logs
    times = np.array([at for at, _ in received])
    states = np.array([_core_state(m) for _, m in received])
    after = times >= resumed
    held_yaw = states[0, 2]  # before a setpoint the controller holds level at this yaw
    recovered_at = envelope.recovery_time(times[after] - resumed, states[after],
                                          np.array([0.0, 0.0, held_yaw]))
    assert np.isfinite(recovered_at), f'not back at the end: {states[-1].tolist()}' + logs
    assert recovered_at <= bound, (recovered_at, bound, at_resume.tolist())
    torques = np.array([[m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                        for _, m in commands])
    assert np.all(np.isfinite(torques)), 'a non-finite torque was published'
    limit = np.maximum(-settings['torque_min'], settings['torque_max'])
    assert np.all(np.abs(torques) <= limit + 1e-9)  # FLU and FRD differ in sign only
    # the freeze left the plant on its last torque for torque_timeout_s, then on none
    frozen = (times > stopped) & (times < resumed + 0.1)
    entry = settings['recovery.rate_entry_factor'] * np.minimum(-settings['rate_min'],
                                                                settings['rate_max'])
    assert figures, 'no /diagnostics from the controller' + logs
    if np.any(np.abs(states[frozen, 3:6]) > entry):
        assert int(figures['recovery_entries']) >= 1, figures
        assert float(figures['time_in_recovery_s']) > 0.0, figures
    assert int(figures['non_finite_outputs']) == 0, figures
    assert not math.isnan(float(figures['time_in_recovery_s'])), figures
