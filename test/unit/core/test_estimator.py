"""The online estimate of 1/I: convergence, bounds, hover, absurd input, and its controllers."""

from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.estimator import (
    InertiaEstimator, NOISE_VAR, P_DD, P_GD, P_GG, PRIOR_GG, REJECTED)
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import pytest

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings(overrides={'estimator': 'rls'})
TS = SETTINGS['ts']
SCALE_RANGE = SETTINGS['rls.inertia_scale_range']


def excite(estimator, plant, torques, noise_std=0.0, seed=0):
    """Drive the plant open loop with each torque held for Ts; feed the estimator."""
    rng = np.random.default_rng(seed)
    history = []
    for torque in torques:
        measured = plant.state + np.r_[np.zeros(3), noise_std * rng.standard_normal(3)]
        estimator.update(measured)
        estimator.hold(torque)
        plant.step_many(torque, TS / 10, 10)
        history.append(estimator.inertia)
    return np.array(history)


def square_waves(count, seed=1, level=0.6):
    """Return torques switching sign at random, within the bounds (a persistent excitation)."""
    rng = np.random.default_rng(seed)
    signs = np.sign(rng.standard_normal((count // 5 + 1, 3))).repeat(5, axis=0)[:count]
    return level * signs * rng.uniform(0.3, 1.0, (count, 3))


@pytest.mark.parametrize('scales', [(1.3, 1.3, 0.8), (0.7, 0.75, 1.25), (1.2, 0.8, 1.0)])
def test_converges_to_the_true_inertia_of_a_wrong_model(scales):
    # the reference is the plant's own inertia, which the estimator never sees
    true = QUAD.replace(ixx=QUAD.ixx * scales[0], iyy=QUAD.iyy * scales[1],
                        izz=QUAD.izz * scales[2])
    plant = QuadrotorPlant(true, max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    # keep the motion slow: the square waves alternate, so the rates stay small
    history = excite(estimator, plant, square_waves(60))
    np.testing.assert_allclose(history[-1], true.inertia, rtol=0.01)
    assert all(estimator.converged())
    report = estimator.report()
    assert report['samples'] == 59 and report['rejected_samples'] == 0
    np.testing.assert_allclose(report['inertia'], true.inertia, rtol=0.01)


def test_learns_a_constant_disturbance_beside_the_gain():
    true = QUAD.replace(ixx=QUAD.ixx * 1.2, iyy=QUAD.iyy * 1.2, izz=QUAD.izz * 1.2)
    plant = QuadrotorPlant(true, max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    disturbance = np.array([0.02, -0.015, 0.01])
    torques = square_waves(80)
    rng = np.random.default_rng(0)
    for torque in torques:
        estimator.update(plant.state)
        estimator.hold(torque)  # the controller knows its own torque, not the disturbance
        plant.step_many(torque + disturbance, TS / 10, 10)
        rng.standard_normal()
    np.testing.assert_allclose(estimator.inertia, true.inertia, rtol=0.02)
    np.testing.assert_allclose(estimator.disturbance_torque, disturbance, atol=3e-3)


def test_bounded_and_finite_under_noise():
    plant = QuadrotorPlant(QUAD.replace(ixx=QUAD.ixx * 1.3), max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    history = excite(estimator, plant, square_waves(1500, seed=4, level=0.3), noise_std=0.05,
                     seed=9)
    low, high = SCALE_RANGE[0] * QUAD.inertia, SCALE_RANGE[1] * QUAD.inertia
    assert np.all(np.isfinite(history))
    assert np.all(history >= low * (1 - 1e-12)) and np.all(history <= high * (1 + 1e-12))
    table = estimator.table
    assert np.all(np.isfinite(table))
    # P never beyond its prior, and positive semi-definite
    assert np.all(table[:, P_GG] <= table[:, PRIOR_GG] * (1 + 1e-12))
    assert np.all(table[:, P_GG] * table[:, P_DD] >= table[:, P_GD] ** 2 * (1 - 1e-9))
    # with 0.05 rad/s of rate noise the estimate still lands near the truth
    np.testing.assert_allclose(history[-1], plant.params.inertia, rtol=0.1)


def test_hover_without_excitation_keeps_the_estimate_and_a_bounded_covariance():
    plant = QuadrotorPlant(QUAD, max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    excite(estimator, plant, square_waves(40))
    learnt = estimator.inertia
    # P = R (sum phi phi')^-1: the information on 1/I is P / R (R is learnt alongside)
    information = estimator.table[:, P_GG] / estimator.tuning[NOISE_VAR]
    estimator.forget_sample()  # a new plant: no pair across the two
    # hover: zero torque, noisy rates around zero, a long time
    history = excite(estimator, QuadrotorPlant(QUAD, max_substep=TS / 10), np.zeros((3000, 3)),
                     noise_std=0.01, seed=3)
    # U = 0 carries no information on 1/I: only its correlation with d moves it, a little
    np.testing.assert_allclose(history, np.tile(learnt, (3000, 1)), rtol=0.01)
    # no wind-up: without excitation nothing was forgotten about 1/I
    table = estimator.table
    assert np.all(table[:, P_GG] / estimator.tuning[NOISE_VAR] <= information * (1 + 1e-9))
    assert np.all(table[:, P_GG] <= table[:, PRIOR_GG])
    assert np.all(np.isfinite(estimator.table))


def test_absurd_but_finite_input_is_rejected_or_clipped_never_non_finite():
    estimator = InertiaEstimator(SETTINGS, QUAD)
    rng = np.random.default_rng(5)
    low, high = SCALE_RANGE[0] * QUAD.inertia, SCALE_RANGE[1] * QUAD.inertia
    for k in range(400):
        scale = 10.0 ** rng.uniform(-6, 12)
        state = np.r_[rng.uniform(-3, 3, 3), scale * rng.standard_normal(3)]
        torque = 10.0 ** rng.uniform(-8, 8) * rng.standard_normal(3)
        estimator.update(state)
        estimator.hold(torque)
        inertia = estimator.inertia
        assert np.all(np.isfinite(inertia)) and np.all(np.isfinite(estimator.table))
        assert np.all(inertia >= low * (1 - 1e-12)) and np.all(inertia <= high * (1 + 1e-12))
        assert np.all(np.isfinite(estimator.report()['rate_margin']))
    assert estimator.report()['rejected_samples'] > 0


def test_a_jump_in_the_state_stream_is_rejected_and_forget_sample_drops_the_pair():
    plant = QuadrotorPlant(QUAD, max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    excite(estimator, plant, square_waves(30))
    before = estimator.inertia
    jumped = plant.state + np.r_[0.0, 0.0, 0.0, 5.0, -5.0, 5.0]  # 500 rad/s^2 in one period
    flags = estimator.update(jumped)
    assert np.all(flags == REJECTED)
    np.testing.assert_array_equal(estimator.inertia, before)
    # a restart: the pending sample is dropped, so the next state starts a new pair
    estimator.hold(np.array([1.0, 1.0, 1.0]))
    estimator.forget_sample()
    samples = estimator.report()['samples']
    estimator.update(np.zeros(6))
    assert estimator.report()['samples'] == samples
    np.testing.assert_array_equal(estimator.inertia, before)


def test_reset_returns_to_the_prior():
    plant = QuadrotorPlant(QUAD.replace(iyy=QUAD.iyy * 1.3), max_substep=TS / 10)
    estimator = InertiaEstimator(SETTINGS, QUAD)
    excite(estimator, plant, square_waves(30))
    estimator.reset()
    np.testing.assert_array_equal(estimator.inertia, QUAD.inertia)
    assert estimator.report()['samples'] == 0 and not any(estimator.converged())


def build(name, **overrides):
    settings = load_controller_settings(overrides={'controller_type': name, **overrides})
    return make_controller(name, settings, QUAD)


def run_open_loop_plant(controller, plant, steps, reference=(0.2, 0.8, 1.3)):
    torques = []
    for _ in range(steps):
        torque, _ = controller.step(plant.state, reference)
        plant.step_many(torque, TS / 10, 10)
        torques.append(torque)
    return np.array(torques)


def test_flmpc_with_the_estimator_off_is_the_paper_law_bit_for_bit():
    plain = build('flmpc')
    switched = build('flmpc', estimator='none', rate_margin=[0.0, 0.0, 0.0])
    assert plain.estimator is None and switched.estimator is None
    first = run_open_loop_plant(plain, QuadrotorPlant(QUAD, max_substep=TS / 10), 60)
    second = run_open_loop_plant(switched, QuadrotorPlant(QUAD, max_substep=TS / 10), 60)
    np.testing.assert_array_equal(first, second)
    assert plain.estimator_report() == {'estimator': 'none', 'rate_margin': [0.0, 0.0, 0.0]}


def test_flmpc_uses_the_estimate_in_the_law_and_in_the_mapped_torque_bounds():
    true = QUAD.replace(ixx=QUAD.ixx * 1.3, iyy=QUAD.iyy * 1.3, izz=QUAD.izz * 1.3)
    controller = build('flmpc', estimator='rls')
    run_open_loop_plant(controller, QuadrotorPlant(true, max_substep=TS / 10), 40)
    estimate = controller.estimator.inertia
    np.testing.assert_allclose(estimate, true.inertia, rtol=0.02)
    # U = I M^-1 (v - N) with the estimated I, and u_lim = U_lim / I_estimated
    np.testing.assert_array_equal(controller.fl.inertia, estimate)
    np.testing.assert_allclose(controller._bounds[1], SETTINGS['torque_max'] / estimate)
    report = controller.estimator_report()
    assert report['estimator'] == 'rls' and all(report['converged'])
    assert set(report) >= {'inertia', 'inertia_std', 'converged', 'samples', 'rate_margin'}
    controller.reset_estimator()
    np.testing.assert_array_equal(controller.fl.inertia, QUAD.inertia)
    np.testing.assert_allclose(controller._bounds[1], SETTINGS['torque_max'] / QUAD.inertia)


def test_reset_keeps_the_estimate_but_pairs_no_samples_across_it():
    true = QUAD.replace(ixx=QUAD.ixx * 0.75, iyy=QUAD.iyy * 0.75)
    controller = build('flmpc', estimator='rls')
    run_open_loop_plant(controller, QuadrotorPlant(true, max_substep=TS / 10), 30)
    learnt, samples = controller.estimator.inertia, controller.estimator_report()['samples']
    controller.reset()  # the node's restart after a gap in the states
    far_away = np.array([0.5, -0.4, 2.0, 1.2, -1.4, 0.9])
    controller.step(far_away, np.zeros(3))
    np.testing.assert_array_equal(controller.estimator.inertia, learnt)
    assert controller.estimator_report()['samples'] == samples


def test_manual_rate_margin_backs_the_rate_bounds_off():
    controller = build('flmpc', rate_margin=[0.1, 0.2, 0.0])
    np.testing.assert_allclose(controller._bounds[3], SETTINGS['rate_max'] - [0.1, 0.2, 0.0])
    np.testing.assert_allclose(controller._bounds[2], SETTINGS['rate_min'] + [0.1, 0.2, 0.0])
    np.testing.assert_allclose(controller.margin, [0.1, 0.2, 0.0])


def test_a_hand_set_margin_beyond_a_quarter_is_kept_and_the_estimate_stays_capped():
    """The estimate's back-off stays within a quarter of a bound; a larger one by hand holds."""
    quarter = 0.25 * np.minimum(-SETTINGS['rate_min'], SETTINGS['rate_max'])
    controller = build('flmpc', estimator='rls', rate_margin=[0.6, 0.1, 0.0])
    plant = QuadrotorPlant(QUAD, max_substep=TS / 10)
    margins = []
    for _ in range(3):  # from P = P0: the estimate asks for the largest back-off first
        controller.step(plant.state, (0.2, 0.8, 1.3))
        margins.append(controller.margin.copy())
    margins = np.array(margins)
    np.testing.assert_allclose(margins[:, 0], 0.6)
    assert np.all(margins[:, 1:] <= quarter[1:] + 1e-12)
    assert np.all(margins[:, 1] >= 0.1)
    np.testing.assert_allclose(margins[0, 1:], quarter[1:])  # the cap is what binds at P0
    np.testing.assert_allclose(controller._bounds[3, 0], SETTINGS['rate_max'][0] - 0.6)


def test_a_margin_that_leaves_the_rates_no_room_is_refused_with_the_reason():
    with pytest.raises(ValueError, match=r'rate_margin\[2\]=1.5 must be below'):
        build('flmpc', rate_margin=[0.0, 0.0, 1.5])
    assert build('flmpc', rate_margin=[0.0, 0.0, 1.4]).margin[2] == pytest.approx(1.4)


def test_ampc_uses_the_estimate_and_lmpc_says_it_does_not():
    true = QUAD.replace(ixx=QUAD.ixx * 1.3, iyy=QUAD.iyy * 1.3, izz=QUAD.izz * 1.3)
    ampc = build('ampc', estimator='rls')
    run_open_loop_plant(ampc, QuadrotorPlant(true, max_substep=TS / 10), 30)
    np.testing.assert_allclose(ampc.estimator.inertia, true.inertia, rtol=0.02)
    np.testing.assert_allclose(ampc._coefficients[3:], 1.0 / ampc.estimator.inertia)
    lmpc = build('lmpc', estimator='rls')
    assert lmpc.estimator is None
    assert lmpc.estimator_report()['estimator'] == 'not used by lmpc'
