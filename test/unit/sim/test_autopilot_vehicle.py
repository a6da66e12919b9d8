"""
The simulated autopilot (flmpc_ros.sim.autopilot) against analytic responses.

References: the first-order step response 1 - exp(-t / tau) and its integral, the
ideal loop's straight line, solve_ivp of the torque plant under the same rate PID
(held over each 1 ms substep), and the delay line's own arithmetic.
"""

import math

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.model import attitude_dynamics
from flmpc_ros.sim.autopilot import (AutopilotVehicle, DelayLine, PX4RateLoop, RATE_LOOPS,
                                     time_to_level)
import numpy as np
import pytest
from scipy.integrate import solve_ivp

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()


def fly(vehicle, duration_s, dt=1e-3):
    """Step the vehicle; return times and states, the first sample before any step."""
    states = [vehicle.state]
    for _ in range(int(round(duration_s / dt))):
        vehicle.step(dt)
        states.append(vehicle.state)
    return np.arange(len(states)) * dt, np.array(states)


@pytest.mark.parametrize('tau_s', [0.01, 0.03, 0.06])
def test_first_order_step_response_is_analytic(tau_s):
    """A roll-rate step: p = u (1 - e^(-t/tau)), phi = u (t - tau (1 - e^(-t/tau)))."""
    vehicle = AutopilotVehicle('first_order', tau_s=tau_s, quad=QUAD, settings=SETTINGS)
    step = 1.2
    vehicle.command(rates_frd=[step, 0.0, 0.0])
    t, states = fly(vehicle, 0.3)
    decay = np.exp(-t / tau_s)
    np.testing.assert_allclose(states[:, 3], step * (1.0 - decay), atol=1e-12)
    np.testing.assert_allclose(states[:, 0], step * (t - tau_s * (1.0 - decay)), atol=1e-9)
    np.testing.assert_allclose(states[:, [1, 2, 4, 5]], 0.0, atol=1e-15)


def test_first_order_pitch_yaw_steps_match_solve_ivp():
    """Steps on all axes at a tilt: Phi_dot = W omega, omega_dot = (u - omega)/tau."""
    tau_s, command = 0.03, np.array([0.4, -0.9, 1.1])
    x0 = np.array([0.3, -0.4, 2.0, 0.1, 0.2, -0.3])
    vehicle = AutopilotVehicle('first_order', tau_s=tau_s, quad=QUAD, x0=x0, settings=SETTINGS)
    vehicle.command(rates_frd=command)
    _, states = fly(vehicle, 0.2)

    def lag(_, s):
        euler = attitude_dynamics(s, np.zeros(3), QUAD.inertia, np.sin, np.cos)[:3]
        return np.concatenate((euler, (command - s[3:6]) / tau_s))

    exact = solve_ivp(lag, (0.0, 0.2), x0, method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(states[-1], exact, atol=1e-9)


def test_ideal_loop_follows_at_once():
    """Ideal: omega equals the setpoint from the command on; phi = p t on the roll axis."""
    vehicle = AutopilotVehicle('ideal', quad=QUAD, settings=SETTINGS)
    vehicle.command(rates_frd=[0.7, 0.0, 0.0])
    np.testing.assert_array_equal(vehicle.state[3:6], [0.7, 0.0, 0.0])
    t, states = fly(vehicle, 0.5)
    np.testing.assert_allclose(states[:, 0], 0.7 * t, atol=1e-12)


@pytest.mark.parametrize('rate_loop', RATE_LOOPS)
def test_setpoints_are_clipped_to_the_rate_bound(rate_loop):
    """A target beyond rate_max is held at rate_max (the autopilot's own limit)."""
    vehicle = AutopilotVehicle(rate_loop, quad=QUAD, rate_max=1.5, settings=SETTINGS)
    vehicle.command(rates_frd=[3.0, -4.0, 0.5])
    np.testing.assert_array_equal(vehicle.rate_setpoint, [1.5, -1.5, 0.5])


def test_px4_pid_matches_the_torque_plant_under_the_same_pid():
    """px4_pid = solve_ivp of eq. 5, the PID's torque held over each 1 ms substep."""
    vehicle = AutopilotVehicle('px4_pid', quad=QUAD, settings=SETTINGS)
    setpoint = np.array([1.0, -0.5, 0.8])
    vehicle.command(rates_frd=setpoint)
    _, states = fly(vehicle, 0.4)
    # the reference: the PX4 PID written out here, independently of cascaded.RatePID
    p_gain, i_gain = SETTINGS['cascaded.rate_p'], SETTINGS['cascaded.rate_i']
    d_gain, limit = SETTINGS['cascaded.rate_d'], SETTINGS['cascaded.integrator_limit']
    u_min, u_max = SETTINGS['torque_min'], SETTINGS['torque_max']
    x, integral, previous, h = np.zeros(6), np.zeros(3), None, 1e-3
    for _ in range(400):
        error = setpoint - x[3:6]
        derivative = np.zeros(3) if previous is None else (x[3:6] - previous) / h
        previous = x[3:6].copy()
        torque = np.clip(p_gain * error + integral - d_gain * derivative, u_min, u_max)
        saturated = ((torque >= u_max) & (error > 0)) | ((torque <= u_min) & (error < 0))
        integral = np.clip(np.where(saturated, integral, integral + i_gain * error * h),
                           -limit, limit)
        x = solve_ivp(lambda _, s: attitude_dynamics(s, torque, QUAD.inertia, np.sin, np.cos),
                      (0.0, h), x, method='DOP853', rtol=1e-12, atol=1e-13).y[:, -1]
    np.testing.assert_allclose(states[-1], x, atol=1e-8)
    assert np.all(np.abs(vehicle.torque) <= u_max)


def rate_step(vehicle, axis, duration_s, step=0.5):
    """Return (t, rate / step) of a rate step on one axis of the vehicle."""
    setpoint = np.zeros(3)
    setpoint[axis] = step
    vehicle.command(rates_frd=setpoint)
    t, states = fly(vehicle, duration_s)
    return t, states[:, 3 + axis] / step


def settled_after(t, response, band=0.05):
    """Return the time after which |response - 1| <= band holds to the end."""
    outside = np.flatnonzero(np.abs(response - 1.0) > band)
    return 0.0 if outside.size == 0 else float(t[outside[-1] + 1])


@pytest.mark.parametrize('axis, t63, overshoot, settle', [
    (0, 0.08, 0.09, 0.77), (1, 0.08, 0.09, 0.77), (2, 0.30, 0.14, 2.5)])
def test_px4_like_rate_steps_look_like_px4_defaults(axis, t63, overshoot, settle):
    """PX4's defaults, 30 ms motors: roll/pitch 63 % at ~0.08 s, 9 % over; yaw ~0.3 s."""
    vehicle = AutopilotVehicle('px4_like', quad=QUAD, settings=SETTINGS)
    t, response = rate_step(vehicle, axis, 4.0)
    assert time_to_level(t, response) == pytest.approx(t63, rel=0.1)
    assert np.max(response) - 1.0 == pytest.approx(overshoot, abs=0.03)
    assert settled_after(t, response) == pytest.approx(settle, rel=0.15)
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(vehicle.state[3 + np.array(others)], 0.0, atol=1e-9)


@pytest.mark.parametrize('yaw_time_s', [0.05, 0.1, 0.3, 0.6])
def test_px4_like_yaw_time_is_settable(yaw_time_s):
    """yaw_time_s scales the yaw loop in time so that its rate step reaches 63 % then."""
    vehicle = AutopilotVehicle('px4_like', quad=QUAD, settings=SETTINGS, yaw_time_s=yaw_time_s,
                               motor_tau_s=0.015)
    t, response = rate_step(vehicle, 2, 3.0 * yaw_time_s + 0.2)
    assert time_to_level(t, response) == pytest.approx(yaw_time_s, rel=0.03)


@pytest.mark.parametrize('motor_tau_s', [0.015, 0.04])
def test_px4_like_motor_lag_slows_roll(motor_tau_s):
    """Motors in the loop: a later 63 % and more overshoot on roll than without them."""
    results = []
    for tau in (0.0, motor_tau_s):
        vehicle = AutopilotVehicle('px4_like', quad=QUAD, settings=SETTINGS, motor_tau_s=tau)
        t, response = rate_step(vehicle, 0, 1.0)
        results.append((time_to_level(t, response), np.max(response)))
    assert results[1][0] > results[0][0] + 1e-3
    assert results[1][1] > results[0][1]


def test_px4_like_loop_pieces_by_hand():
    """The loop's pieces against their definitions: gyro filter, yaw filter, authority, windup."""
    loop = PX4RateLoop(torque_max=(1.0, 1.0, 1.0), motor_tau_s=0.0, h=1e-3)
    # a held rate error: the normalized P torque K P e once the 40 Hz gyro filter settled
    rates = np.array([0.2, -0.1, 0.0])
    for _ in range(200):
        torque = loop.update(np.zeros(3), rates)
    np.testing.assert_allclose(loop.gyro_state[0], rates, atol=1e-9)
    # the torque used the integrator before this period's update (I e h later)
    expected_roll = -0.15 * 0.2 + loop.integrator[0] - 0.2 * (-0.2) * 1e-3
    assert torque[0] == pytest.approx(expected_roll, abs=1e-6)
    # a saturating yaw error: the 2 Hz low-pass reaches 63 % of +1 after 1 / (2 pi 2 Hz)
    loop.reset()
    steps = int(round(1.0 / (2.0 * math.pi * 2.0) / 1e-3))
    for _ in range(steps):
        torque = loop.update(np.array([0.0, 0.0, 20.0]), np.zeros(3))
    assert torque[2] / 0.3 == pytest.approx(1.0 - math.exp(-1.0), abs=0.01)
    # saturated the whole time: the integrator did not wind up beyond what P alone gave
    assert loop.integrator[2] == pytest.approx(0.0, abs=1e-12)


def test_attitude_target_runs_the_p_law():
    """An attitude alone: the roll error decays as exp(-K t) with the P gain (ideal loop)."""
    vehicle = AutopilotVehicle('ideal', quad=QUAD, settings=SETTINGS, attitude_rate_hz=1000.0)
    vehicle.command(attitude_euler=[0.1, 0.0, 0.0])
    t, states = fly(vehicle, 0.6)
    gain = SETTINGS['cascaded.attitude_p'][0]
    # the law runs at 1 kHz on the state held over each ms: a forward-Euler decay
    expected = 0.1 * (1.0 - (1.0 - gain * 1e-3) ** np.arange(len(t)))
    np.testing.assert_allclose(states[:, 0], expected, atol=2e-4)


def test_attitude_with_rates_adds_the_feed_forward():
    """Rates beside an attitude are added to the P law's output."""
    vehicle = AutopilotVehicle('ideal', quad=QUAD, settings=SETTINGS)
    vehicle.command(rates_frd=[0.0, 0.0, 0.3], attitude_euler=[0.0, 0.0, 0.0])
    np.testing.assert_allclose(vehicle.rate_setpoint, [0.0, 0.0, 0.3], atol=1e-12)


def test_bad_commands_are_refused():
    vehicle = AutopilotVehicle('first_order', quad=QUAD, settings=SETTINGS)
    with pytest.raises(ValueError, match='rates_frd'):
        vehicle.command(rates_frd=[math.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match='needs'):
        vehicle.command()
    with pytest.raises(ValueError, match='rate_loop'):
        AutopilotVehicle('second_order')


def test_delay_line_latency_jitter_and_order():
    """Each message arrives latency +- jitter after it was sent, in order, reproducibly."""
    def arrivals(seed):
        line = DelayLine(0.05, 0.01, seed=seed)
        for k in range(200):
            line.send(0.002 * k, k)
        times = {}
        for tick in range(1000):
            for _, payload in line.receive(tick * 1e-3):
                times[payload] = tick * 1e-3
        return times

    times = arrivals(3)
    assert sorted(times) == list(range(200))
    order = [times[k] for k in range(200)]
    assert order == sorted(order)  # ordered: nothing overtakes
    delays = np.array([times[k] - 0.002 * k for k in range(200)])
    assert np.all(delays >= 0.04 - 1e-3) and np.all(delays <= 0.06 + 1e-3 + 0.02)
    assert times == arrivals(3)
    assert times != arrivals(4)


def test_delay_line_loss_fraction():
    line = DelayLine(0.0, 0.0, loss=0.05, seed=1)
    kept = sum(line.send(float(k), k) for k in range(20000))
    assert line.lost == 20000 - kept
    assert abs(line.lost / 20000 - 0.05) < 0.006  # binomial: 4 standard deviations
