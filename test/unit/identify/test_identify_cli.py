"""
flmpc-identify against logs with a known rate loop.

References: a synthetic log made here with scipy.signal.lsim of the continuous transfer
function e^(-d s) / ((tau1 s + 1)(tau2 s + 1)) (independent of the fit's own
simulation), the PX4-like vehicle's measured rate steps, and PX4's SITL log where present.
"""

from pathlib import Path

from flmpc_ros.core.config import load_controller_settings, read_parameter_file
from flmpc_ros.core.rate_loop import RateLoopModel
from flmpc_ros.identify import cli
from flmpc_ros.sim.autopilot import AutopilotVehicle, time_to_level
import numpy as np
import pytest
from scipy import signal

TRUTH = {'tau1': (0.03, 0.05, 0.2), 'tau2': (0.01, 0.0, 0.08), 'delay': (0.02, 0.01, 0.04)}
ULOG = Path(__file__).resolve().parents[3].parent / 'shared' / 'data' / \
    'px4_sitl_torque_setpoints.ulg'


def synthetic_log(seed=3, duration_s=12.0, hold_s=1.2, noise=0.01):
    """Return a log of random setpoint steps through the true loop, rates at 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1e-3)
    steps = rng.uniform(-1.0, 1.0, (int(duration_s / hold_s) + 1, 3))
    setpoint = steps[(t // hold_s).astype(int)]
    rate = np.empty_like(setpoint)
    for axis in range(3):
        tau1, tau2, delay = (TRUTH[k][axis] for k in ('tau1', 'tau2', 'delay'))
        system = signal.lti([1.0], np.polymul([tau1, 1.0], [tau2, 1.0]))
        delayed = np.interp(t - delay, t, setpoint[:, axis], left=setpoint[0, axis])
        rate[:, axis] = signal.lsim(system, delayed, t)[1]
    every = slice(None, None, 10)
    return {'t_setpoint': t[::20], 'setpoint': setpoint[::20],
            't_rate': t[every], 'rate': rate[every] + rng.normal(0.0, noise, rate[every].shape)}


def run_tool(tmp_path, log_path):
    out = tmp_path / 'rate_loop.yaml'
    code = cli.main([str(log_path), '--out', str(out)])
    return code, out, read_parameter_file(out)


def test_synthetic_truth_is_recovered_within_ten_percent(tmp_path):
    """Each axis's 63 % time, lag sum and dead time from the parameter file vs the truth."""
    log = tmp_path / 'synthetic.npz'
    np.savez(log, **synthetic_log())
    code, out, values = run_tool(tmp_path, log)
    assert code == 0
    fitted = RateLoopModel(values['rate_loop_tau_s'], values['rate_loop_tau2_s'],
                           values['rate_loop_delay_s'])
    truth = RateLoopModel(TRUTH['tau1'], TRUTH['tau2'], TRUTH['delay'])
    np.testing.assert_allclose(fitted.time_to_63(), truth.time_to_63(), rtol=0.1)
    # the response's mean delay tau1 + tau2 + d (its first moment); how it splits between
    # a short second lag and the dead time is hardly seen at 100 Hz

    def mean_delay(model):
        return np.add(np.add(model.tau1_s, model.tau2_s), model.delay_s)
    np.testing.assert_allclose(mean_delay(fitted), mean_delay(truth), rtol=0.1)
    text = out.read_text()
    assert text.count('nrmse') == 3 and 'rate_loop_uncertainty' in text
    # the two lags have a peak gain of 1; from 12 s of steps with 0.01 rad/s of noise the
    # estimate comes out high (the safe side), by under a fifth
    implied = 1.0 / (1.0 - np.asarray(values['rate_margin']) / 1.5)
    assert np.all(implied >= 1.0) and np.all(implied < 1.2), implied


def test_px4_like_vehicle_log_gives_its_measured_63_percent_times(tmp_path):
    """Open-loop steps on the PX4-like vehicle: the fit's 63 % time vs its measured one."""
    rng = np.random.default_rng(5)
    vehicle = AutopilotVehicle('px4_like')
    t_sp, sp, t_rate, rate = [], [], [], []
    for k in range(12000):
        if k % 1500 == 0:
            vehicle.command(rates_frd=rng.uniform(-0.8, 0.8, 3))
        if k % 10 == 0:
            t_sp.append(k * 1e-3)
            sp.append(vehicle.rate_setpoint)
            t_rate.append(k * 1e-3)
            rate.append(vehicle.state[3:6])
        vehicle.step(1e-3)
    log = tmp_path / 'px4_like.npz'
    np.savez(log, t_setpoint=t_sp, setpoint=sp, t_rate=t_rate, rate=rate)
    code, _, values = run_tool(tmp_path, log)
    assert code == 0
    fitted = RateLoopModel(values['rate_loop_tau_s'], values['rate_loop_tau2_s'],
                           values['rate_loop_delay_s']).time_to_63()
    measured = []
    for axis in range(3):
        probe = AutopilotVehicle('px4_like')
        setpoint = np.zeros(3)
        setpoint[axis] = 0.5
        probe.command(rates_frd=setpoint)
        response = [0.0]
        for _ in range(1500):
            probe.step(1e-3)
            response.append(probe.state[3 + axis] / 0.5)
        measured.append(time_to_level(np.arange(len(response)) * 1e-3, np.array(response)))
    np.testing.assert_allclose(fitted, measured, rtol=0.1)


def test_a_log_without_motion_keeps_the_shipped_values(tmp_path):
    """A setpoint that never moves: no fit, the shipped values, exit code 1."""
    t = np.arange(0.0, 3.0, 0.01)
    log = tmp_path / 'still.npz'
    np.savez(log, t_setpoint=t, setpoint=np.zeros((len(t), 3)), t_rate=t,
             rate=np.zeros((len(t), 3)))
    code, out, values = run_tool(tmp_path, log)
    assert code == 1
    assert 'no usable fit' in out.read_text()
    assert len(values['rate_loop_tau_s']) == 3


@pytest.mark.skipif(not ULOG.exists(), reason='../shared/data/px4_sitl_torque_setpoints.ulg '
                    'absent')
def test_px4_sitl_ulog_is_read_and_judged(tmp_path):
    """PX4's log: the topics read as finite FRD series; every axis gets a verdict."""
    t_sp, sp, t_rate, rate = cli.read_ulog(ULOG)
    assert len(t_sp) > 100 and len(t_rate) > 100
    assert np.all(np.isfinite(sp)) and np.all(np.isfinite(rate))
    assert np.all(np.diff(t_rate) >= 0.0)
    code, out, values = run_tool(tmp_path, ULOG)
    text = out.read_text()
    assert all(axis in text for axis in ('roll:', 'pitch:', 'yaw:'))
    assert code in (0, 1) and len(values['rate_loop_delay_s']) == 3


def test_an_overshooting_loop_gets_the_rate_margin_of_its_peak_gain(tmp_path):
    """Second-order loops (zeta 0.35 / 0.5 / 0.7): rate_margin from G's closed form."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 60.0, 0.005)
    hold = int(round(1.5 / 0.005))
    setpoint = np.repeat(rng.uniform(-0.8, 0.8, (len(t) // hold + 1, 3)), hold, axis=0)[:len(t)]
    rate = np.empty_like(setpoint)
    zetas = (0.35, 0.5, 0.7)
    for axis, zeta in enumerate(zetas):
        loop = signal.lti([900.0], [1.0, 60.0 * zeta, 900.0])
        rate[:, axis] = signal.lsim(loop, setpoint[:, axis], t, interp=False)[1]
    log = tmp_path / 'overshoot.npz'
    np.savez(log, t_setpoint=t, setpoint=setpoint, t_rate=t[::2],
             rate=rate[::2] + rng.normal(0.0, 0.005, rate[::2].shape))
    code, out, values = run_tool(tmp_path, log)
    assert code == 0
    bound = 1.5  # config/flmpc.yaml's rate bounds
    implied = 1.0 / (1.0 - np.asarray(values['rate_margin']) / bound)
    overshoot = np.exp(-np.pi * np.array(zetas) / np.sqrt(1.0 - np.square(zetas)))
    truth = (1.0 + overshoot) / (1.0 - overshoot)
    assert np.all(implied >= truth * 0.99) and np.all(implied < truth * 1.1), (implied, truth)
    assert out.read_text().count('peak gain') == 3
    load_controller_settings(overrides={'rate_margin': values['rate_margin']})  # accepted
