"""
A tumbled vehicle through ROS, in real time: sim_node, controller and reference over DDS.

- ``flmpc-closed-loop --realtime --scenario tumble``: the plant starts spinning at
  100 rad/s (config/scenarios/tumble.yaml); the controller's recovery supervisor must
  bring it back within 0.02 rad (and 0.05 rad/s) inside the bound
  |I omega_0| / U_max + pi / omega_max + 1.5 s, and its /diagnostics must show the
  recovery (an entry, time spent in it).
- sim_node's ``torque_timeout_s``: a controller that falls silent no longer drives the
  plant; the torque goes to zero and the timeout is counted.

Each test uses its own ROS_DOMAIN_ID (81, 82).
"""

import json
from pathlib import Path
import subprocess
import sys
import time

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

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RUN_TIMEOUT_S = 150.0
TUMBLE_DOMAIN, TIMEOUT_DOMAIN = 81, 82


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
