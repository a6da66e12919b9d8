"""
Delay compensation: predicting the measured state to when the torque acts.

The references are scipy's solve_ivp for the prediction itself, and explicit
simulations of loops whose torque takes effect a while after the state it was computed
from: one control period, or state ages that vary from step to step.
"""

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.delay import predict_state, predict_state_through, torques_in_effect
from flmpc_ros.core.model import attitude_dynamics
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest
from scipy.integrate import solve_ivp

QUAD = load_quadrotor_params()
CASE2 = [0.2, 0.8, 1.3]


@pytest.mark.parametrize('horizon_s', [0.0005, 0.007, 0.012, 0.03, 0.51])
def test_predict_state_solves_the_model_over_the_horizon(horizon_s):
    """predict_state equals solve_ivp of eq. 5 with the torque held, to 1e-10."""
    x = np.array([0.1, -0.2, 0.3, 1.5, -1.4, 1.2])
    torque = np.array([0.05, -0.02, 0.01])
    exact = solve_ivp(lambda _, s: attitude_dynamics(s, torque, QUAD.inertia, np.sin, np.cos),
                      (0.0, horizon_s), x,
                      method='DOP853', rtol=1e-13, atol=1e-14).y[:, -1]
    np.testing.assert_allclose(predict_state(QUAD, x, torque, horizon_s), exact, atol=1e-10)


def test_predict_state_over_zero_is_a_copy():
    x = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2])
    predicted = predict_state(QUAD, x, np.zeros(3), 0.0)
    np.testing.assert_array_equal(predicted, x)
    assert predicted is not x


def delayed_loop(compensate: bool, delay_steps: int = 10, sub_dt: float = 0.001):
    """
    Case 2 where each torque acts ``delay_steps`` ms after its state was measured.

    Return the final state, the controller's failed QPs and the largest body rate seen.
    """
    controller = make_controller('flmpc', load_controller_settings(), QUAD)
    plant = QuadrotorPlant(QUAD)
    acting, fastest = np.zeros(3), 0.0
    for _ in range(500):
        x = plant.state
        if compensate:
            x = predict_state(QUAD, x, acting, delay_steps * sub_dt)
        torque, _ = controller.step(x, CASE2)
        for j in range(10):
            if j == delay_steps:
                acting = torque
            plant.step(acting, sub_dt)
            fastest = max(fastest, np.max(np.abs(plant.state[3:])))
        if delay_steps >= 10:
            acting = torque
    return plant.state, controller.failures, fastest


@pytest.mark.parametrize('compensate', [False, True])
def test_one_period_delay_needs_compensation(compensate):
    """
    With a full-period delay FLMPC overshoots its rate bounds unless the state is predicted.

    Uncompensated, the rates pass the 1.5 rad/s bound by more than half and the hard QP
    is infeasible on many steps; the soft-bound fallback brings the loop back (before it
    existed, this loop diverged). Predicted over the delay, the bounds hold.
    """
    final, failures, fastest = delayed_loop(compensate)
    assert np.max(np.abs(final[:3] - CASE2)) < 0.01
    if compensate:
        assert failures == 0 and fastest < 1.5 * 1.01
    else:
        assert failures > 10 and fastest > 1.5 * 1.5


def _solve_ivp_through(x, segments):
    """Integrate eq. 5 with solve_ivp over (duration_s, torque) segments, one after another."""
    for duration_s, torque in segments:
        x = solve_ivp(
            lambda _, s, u=np.asarray(torque): attitude_dynamics(s, u, QUAD.inertia, np.sin,
                                                                 np.cos),
            (0.0, duration_s), x, method='DOP853', rtol=1e-13, atol=1e-14).y[:, -1]
    return x


def test_predict_state_through_holds_each_torque_in_turn():
    """Three torques at offsets 0, 4 and 11 ms over 23 ms equal solve_ivp segment by segment."""
    x = np.array([0.1, -0.2, 0.3, 1.5, -1.4, 1.2])
    torques = [np.array([0.3, -0.2, 0.1]), np.array([-0.5, 0.4, 0.0]), np.array([1.0, 1.0, -1.0])]
    schedule = list(zip([0.0, 0.004, 0.011], torques))
    exact = _solve_ivp_through(x, list(zip([0.004, 0.007, 0.012], torques)))
    np.testing.assert_allclose(predict_state_through(QUAD, x, schedule, 0.023), exact,
                               atol=1e-10)
    # a horizon that ends inside the second segment never uses the third torque
    exact = _solve_ivp_through(x, list(zip([0.004, 0.002], torques)))
    np.testing.assert_allclose(predict_state_through(QUAD, x, schedule, 0.006), exact,
                               atol=1e-10)
    np.testing.assert_array_equal(predict_state_through(QUAD, x, schedule[:1], 0.01),
                                  predict_state(QUAD, x, torques[0], 0.01))


@pytest.mark.parametrize('schedule, message', [
    ([], 'at least one'), ([(0.0, np.zeros(3)), (0.005, np.ones(3)), (0.002, np.zeros(3))],
                           'must not decrease')])
def test_predict_state_through_refuses_a_bad_schedule(schedule, message):
    with pytest.raises(ValueError, match=message):
        predict_state_through(QUAD, np.zeros(6), schedule, 0.01)


def test_torques_in_effect_starts_with_the_one_acting_at_the_state_time():
    """Sent at 10, 20, 30 ms, acting 2 ms later; a state of 21 ms: the 10 ms one, then two."""
    sent = [(10_000_000, 'a'), (20_000_000, 'b'), (30_000_000, 'c')]
    schedule = torques_in_effect(sent, 21_000_000, 2_000_000)
    assert [torque for _, torque in schedule] == ['a', 'b', 'c']
    np.testing.assert_allclose([offset for offset, _ in schedule], [0.0, 0.001, 0.011])
    assert [t for _, t in torques_in_effect(sent, 32_000_000, 2_000_000)] == ['c']
    first, = torques_in_effect([], 5, 0)  # nothing sent yet: nothing acts
    np.testing.assert_array_equal(first[1], np.zeros(3))
    assert [t for _, t in torques_in_effect(sent, 5_000_000, 0)][1:] == ['a', 'b', 'c']


def varying_age_loop(with_history: bool, ages_ms=(5, 10, 15, 20, 25), seed=0):
    """
    Case 2 in the real-time pattern seen on a loaded machine, in 1 ms plant steps.

    Every 10 ms the controller gets the state sampled on a 4 ms grid ``age`` ms ago,
    predicts it to when its torque acts (2 ms after sending) and sends. The prediction
    uses the torques that were sent since (``torques_in_effect``), or the last one only.
    Return the controller's failed QPs, the largest body rate and the final error.
    """
    rng = np.random.default_rng(seed)
    # the law alone: the recovery supervisor would rescue the arm this test shows failing
    controller = make_controller('flmpc', load_controller_settings(
        overrides={'recovery.enabled': False}), QUAD)
    plant, history = QuadrotorPlant(QUAD), {0: np.zeros(6)}
    sent, transport_ns, ms = [], 2_000_000, 1_000_000
    fastest = 0.0
    for t in range(3000):
        if t % 10 == 0:
            measured = max(0, (t - int(rng.choice(ages_ms))) // 4 * 4)
            horizon = (t - measured) * 1e-3 + transport_ns * 1e-9
            if with_history:
                schedule = torques_in_effect(sent, measured * ms, transport_ns)
            else:
                schedule = [(0.0, sent[-1][1] if sent else np.zeros(3))]
            x = predict_state_through(QUAD, history[measured], schedule, horizon)
            torque, _ = controller.step(x, CASE2)
            sent.append((t * ms, torque))
        acting = [u for sent_ns, u in sent if sent_ns + transport_ns <= t * ms]
        plant.step(acting[-1] if acting else np.zeros(3), 1e-3)
        history[t + 1] = plant.state
        fastest = max(fastest, np.max(np.abs(plant.state[3:])))
    return controller.failures, fastest, np.max(np.abs(plant.state[:3] - CASE2))


def test_states_older_than_a_period_need_the_torques_sent_since():
    """
    States 5-25 ms old: predicted with every torque sent since, the loop keeps its bounds.

    Holding the last torque alone over the state's whole age lost the vehicle (the
    real-time closed loop's failure on a loaded machine); that arm is the reference here.
    """
    failures, fastest, error = varying_age_loop(with_history=True)
    assert failures == 0 and fastest < 1.5 * 1.01 and error < 0.02
    failures, fastest, error = varying_age_loop(with_history=False)
    assert failures > 100 and fastest > 5.0 and error > 1.0
