"""Controllers: QP solutions vs a second solver, exact constraint mapping, bad input."""

import clarabel
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import make_controller
from flmpc_ros.core.controllers.base import canonical_attitude
from flmpc_ros.core.model import euler_rate_matrix_inverse, QuadrotorPlant
import numpy as np
import pytest
from scipy import sparse

QUAD = load_quadrotor_params()
CASE2 = np.array([0.2, 0.8, 1.3])
VARIANTS = [
    ('flmpc', {'solver': 'osqp', 'constraint_mode': 'exact', 'mn_along_horizon': False}),
    ('flmpc', {'solver': 'osqp', 'constraint_mode': 'exact', 'mn_along_horizon': True}),
    ('flmpc', {'solver': 'osqp', 'constraint_mode': 'paper', 'mn_along_horizon': False}),
    ('flmpc', {'solver': 'osqp', 'constraint_mode': 'paper', 'mn_along_horizon': True}),
    ('flmpc', {'solver': 'osqp', 'rate_constraint': 'soft', 'rate_slack_weight': 100.0}),
    ('flmpc', {'solver': 'daqp', 'rate_constraint': 'soft', 'rate_slack_weight': 100.0}),
    ('flmpc', {'solver': 'daqp'}),
    ('flmpc', {'solver': 'daqp', 'constraint_mode': 'paper'}),
    ('lmpc', {'solver': 'osqp'}),
    ('lmpc', {'solver': 'daqp'}),
    ('ampc', {'solver': 'osqp'}),
    ('ampc', {'solver': 'daqp'}),
]


def build(name, **overrides):
    """Build a controller (the law itself, without the recovery supervisor) plus overrides."""
    # the supervisor flies states these tests put the law in (test_recovery.py tests that)
    overrides.setdefault('recovery.enabled', False)
    settings = load_controller_settings(overrides={'controller_type': name, **overrides})
    return make_controller(name, settings, QUAD)


def run(controller, steps, reference=CASE2, x0=None):
    """Run a closed loop on the nonlinear plant and return the plant."""
    plant = QuadrotorPlant(QUAD, x0)
    for _ in range(steps):
        torque, _ = controller.step(plant.state, reference)
        plant.step(torque, controller.settings['ts'])
    return plant


def solve_with_clarabel(controller, duals=False):
    """
    Solve the controller's current QP (P, q, A, l, u) with Clarabel, an interior-point code.

    ``duals``: also return, per row of A, the larger of the multipliers of its two sides.
    """
    p = sparse.csc_matrix(np.triu(controller.hessian))
    a = controller.a_dense
    lo, hi = controller.lower, controller.upper
    finite_hi, finite_lo = hi < 1e20, lo > -1e20
    # Clarabel's form: A x + s = b, s in cone; l <= Ax <= u becomes Ax <= u and -Ax <= -l
    a_stack = sparse.csc_matrix(np.vstack((a[finite_hi], -a[finite_lo])))
    b = np.concatenate((hi[finite_hi], -lo[finite_lo]))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(p, controller.q_vector, a_stack, b,
                                    [clarabel.NonnegativeConeT(len(b))], settings)
    solution = solver.solve()
    assert str(solution.status) == 'Solved'
    if not duals:
        return np.array(solution.x)
    z, rows = np.array(solution.z), np.zeros(len(hi))
    rows[finite_hi] = z[:finite_hi.sum()]
    rows[finite_lo] = np.maximum(rows[finite_lo], z[finite_hi.sum():])
    return np.array(solution.x), rows


@pytest.mark.parametrize('name,overrides', VARIANTS)
def test_qp_solution_matches_second_solver(name, overrides):
    """At states along a case-2 run, OSQP's plan equals Clarabel's on the same QP to 1e-4."""
    controller = build(name, **{'osqp.eps_abs': 1e-8, 'osqp.eps_rel': 1e-8,
                                'osqp.max_iter': 100000, **overrides})
    plant = QuadrotorPlant(QUAD)
    checked = 0
    for k in range(60):
        torque, info = controller.step(plant.state, CASE2)
        if k % 10 == 0:
            assert not info.fallback_used
            reference = solve_with_clarabel(controller)
            scale = max(1.0, np.max(np.abs(reference[:controller.n_dv])))
            assert np.max(np.abs(controller.plan - reference[:controller.n_dv])) <= 1e-4 * scale
            checked += 1
        plant.step(torque, controller.settings['ts'])
    assert checked == 6


@pytest.mark.parametrize('name,overrides', [
    ('flmpc', {'solver': 'daqp'}), ('flmpc', {'solver': 'osqp'}),
    ('flmpc', {'solver': 'daqp', 'constraint_mode': 'paper'}),
    ('flmpc', {'solver': 'osqp', 'rate_constraint': 'soft', 'rate_slack_weight': 100.0}),
    ('lmpc', {'solver': 'daqp'}), ('lmpc', {'solver': 'osqp'}), ('ampc', {'solver': 'daqp'})])
def test_active_constraints_are_the_rows_with_a_multiplier(name, overrides):
    """The count is the rows Clarabel gives a multiplier (the slacks' s >= 0 not counted)."""
    controller = build(name, **{'osqp.eps_abs': 1e-9, 'osqp.eps_rel': 1e-9,
                                'osqp.max_iter': 100000, **overrides})
    counted = controller.n_rows - (3 if controller.soft else 0)
    plant, seen = QuadrotorPlant(QUAD), []
    for _ in range(40):
        torque, info = controller.step(plant.state, CASE2)
        _, multipliers = solve_with_clarabel(controller, duals=True)
        seen.append((info.active_constraints, int(np.sum(multipliers[:counted] > 1e-6))))
        plant.step(torque, controller.settings['ts'])
    ours, clarabel_count = np.array(seen).T
    assert clarabel_count.max() > 0  # the run does reach its bounds
    np.testing.assert_array_equal(ours, clarabel_count)


def incremental_rollout(ad, bd, z, z_prev, d_v, np_, nc):
    """Explicit step-by-step rollout of z[k+1] = Ad dz[k] + Bd dv[k] + z[k]."""
    states, delta, current = [], z - z_prev, z.copy()
    for i in range(np_):
        dv = d_v[3 * i:3 * i + 3] if i < nc else np.zeros(3)
        nxt = ad @ delta + bd @ dv + current
        delta, current = nxt - current, nxt
        states.append(nxt)
    return np.array(states)


def test_exact_mapping_agrees_with_direct_torque_and_rate_check():
    """
    Exact mode, held M/N: a dV satisfies the QP rows iff its torques and rates are in bounds.

    The torques and rates a dV implies are computed from the FL law and an explicit rollout.
    """
    from flmpc_ros.core.prediction import target_system, zoh
    controller2 = build('flmpc', constraint_mode='exact', mn_along_horizon=False,
                        rate_constraint='hard')
    plant2 = run(controller2, 25)
    # the memory (z[k-1], v[k-1]) that the next step's QP is built from
    z_prev, v_prev_at_step = controller2.prev_state.copy(), controller2.prev_input.copy()
    controller2.step(plant2.state, CASE2)
    z = controller2.fl.to_z(plant2.state)
    ad, bd = zoh(*target_system(controller2.settings['fl_gains']), controller2.ts)
    n, _ = controller2.fl.n_and_m(z)
    w_inv = euler_rate_matrix_inverse(z[0], z[2])
    rng = np.random.default_rng(3)
    inside = outside = 0
    for _ in range(400):
        d_v = rng.normal(scale=rng.choice([5.0, 30.0, 120.0]), size=controller2.n_dv)
        values = controller2.a_dense @ d_v
        by_rows = bool(np.all(values >= controller2.lower - 1e-9)
                       and np.all(values <= controller2.upper + 1e-9))
        v = v_prev_at_step + np.cumsum(d_v.reshape(-1, 3), axis=0)
        torques = QUAD.inertia * (w_inv @ (v - n).T).T
        states = incremental_rollout(ad, bd, z, z_prev, d_v, controller2.np_, controller2.nc)
        rates = (w_inv @ states[:, 1::2].T).T
        direct = bool(np.all(torques >= controller2.torque_min - 1e-9)
                      and np.all(torques <= controller2.torque_max + 1e-9)
                      and np.all(np.abs(rates) <= controller2.rate_max + 1e-9))
        assert by_rows == direct
        inside += direct
        outside += not direct
    assert inside > 20 and outside > 20


@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc', 'cascaded'])
def test_torque_within_bounds_and_finite_in_closed_loop(name):
    """Every torque of a case-2 run is finite and within the bounds."""
    controller = build(name)
    plant = QuadrotorPlant(QUAD)
    for _ in range(200):
        torque, info = controller.step(plant.state, CASE2)
        assert np.all(np.isfinite(torque))
        assert np.all(torque <= controller.torque_max + 1e-12)
        assert np.all(torque >= controller.torque_min - 1e-12)
        plant.step(torque, 0.01)


@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc', 'cascaded'])
@pytest.mark.parametrize('bad', [
    ([np.nan, 0, 0, 0, 0, 0], [0, 0, 0], 'state'),
    ([0, 0, np.inf, 0, 0, 0], [0, 0, 0], 'state'),
    ([0, 0, 0, 0, 0, 0], [0, np.nan, 0], 'reference'),
    ([0, 0, 0, 0, 0], [0, 0, 0], 'state'),
    ([0, 0, 0, 0, 0, 0], [0, 0], 'reference'),
])
def test_bad_input_raises_value_error(name, bad):
    """A non-finite or wrongly shaped state or reference is refused, naming which."""
    state, reference, what = bad
    with pytest.raises(ValueError, match=what):
        build(name).step(state, reference)


@pytest.mark.parametrize('theta_deg', [89.9, 90.0, -90.0, 95.0, 180.0])
def test_singularity_saturate_gives_finite_torque(theta_deg):
    """At and beyond theta = 90 deg the guarded FLMPC returns a finite, bounded torque."""
    controller = build('flmpc')
    state = [0.1, np.deg2rad(theta_deg), 0.2, 0.3, -0.2, 0.1]
    with np.errstate(all='raise'):
        torque, info = controller.step(state, CASE2)
    # a pitch beyond 90 deg is the attitude (phi + pi, 180 deg - theta, psi + pi): 95 deg is
    # 85 deg (at the guard), 180 deg is level pitch, far from the singularity
    pitch = canonical_attitude(*state[:3])[1]
    assert np.all(np.isfinite(torque))
    assert info.guard_active == (abs(pitch) > np.deg2rad(controller.settings['theta_guard_deg']))
    assert info.guard_active or theta_deg > 90.0
    assert np.all(np.abs(torque) <= controller.torque_max)


def test_singularity_fail_mode_raises():
    """In 'fail' mode the guard raises a ValueError that names theta."""
    controller = build('flmpc', theta_guard_mode='fail')
    with pytest.raises(ValueError, match='theta'):
        controller.step([0, np.pi / 2, 0, 0, 0, 0], CASE2)


@pytest.mark.parametrize('overrides,what', [
    ({'prediction_horizon': 5, 'control_horizon': 8}, 'control_horizon'),
    ({'flmpc.q': [-1.0, 1, 1, 1, 1, 1]}, 'flmpc.q'),
    ({'lmpc.r': [0.0, 1.0, 1.0]}, 'lmpc.r'),
    ({'torque_min': [-1.0, 0.0, -1.0], 'torque_max': [1.0, 0.0, 1.0]}, 'torque_min'),
    ({'rate_min': [-1.0, -1.0, -1.0], 'rate_max': [1.0, -1.0, 1.0]}, 'rate_max'),
])
def test_bad_settings_raise_value_error(overrides, what):
    """Invalid settings never reach a controller: ValueError names the parameter."""
    with pytest.raises(ValueError, match=what.replace('.', r'\.')):
        make_controller('flmpc', {**overrides}, QUAD)


def test_unknown_controller_name():
    """An unknown name is refused with the list of known ones."""
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        make_controller('pid', load_controller_settings(), QUAD)


@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc'])
def test_solver_failure_falls_back_and_recovers(name):
    """
    An iteration limit of 1 makes OSQP fail: the fallback is finite and bounded.

    Each failure is counted, and with a sane limit the same controller solves again.
    """
    controller = build(name, solver='osqp', **{'osqp.max_iter': 1})
    plant = QuadrotorPlant(QUAD)
    for _ in range(20):
        torque, info = controller.step(plant.state, CASE2)
        assert info.fallback_used and np.all(np.isfinite(torque))
        assert np.all(np.abs(torque) <= controller.torque_max)
        plant.step(torque, 0.01)
    assert controller.failures == 20
    controller.qp.solver.update_settings(max_iter=4000)
    torque, info = controller.step(plant.state, CASE2)
    assert not info.fallback_used and controller.failures == 20


@pytest.mark.parametrize('solver, infeasible, tolerance', [
    ('daqp', 'daqp exit -1', 1e-9), ('osqp', 'primal infeasible', 1e-5)])
@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc'])
def test_hard_rate_bounds_infeasible_state_is_answered_by_soft_bounds(
        name, solver, infeasible, tolerance):
    """
    Rates of 8 rad/s against hard bounds of 1.5: the QP is infeasible, the fallback is soft.

    The reference is a controller built with soft rate bounds: its first torque, which
    brakes every axis at the torque bound.
    """
    state = [0, 0, 0, 8.0, -8.0, 8.0]
    hard = build(name, solver=solver, rate_constraint='hard')
    torque, info = hard.step(state, CASE2)
    assert info.fallback_used and 'soft rate bounds' in info.status
    assert infeasible in info.status and hard.failures == 1
    soft_torque, soft_info = build(name, solver=solver, rate_constraint='soft').step(
        state, CASE2)
    assert not soft_info.fallback_used
    np.testing.assert_allclose(torque, soft_torque, atol=tolerance)
    np.testing.assert_allclose(torque, [-1.0, 1.0, -1.0], atol=tolerance)


@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc'])
def test_a_rate_kick_beyond_hard_bounds_is_recovered_like_soft_bounds(name):
    """
    A pitch-rate kick of 4 rad/s: hard bounds recover through the soft fallback.

    Before, the shifted previous plan kept pushing and the vehicle was lost (every step
    failed). The reference is a controller with soft rate bounds run beside it on its
    own plant: where the hard QP is feasible the exact penalty gives its solution, where
    it is not the fallback is the soft QP, so the two closed loops agree.
    """
    kick = [0.0, 0.0, 0.0, 0.0, 4.0, 0.0]
    hard, soft = build(name), build(name, rate_constraint='soft')
    plants = QuadrotorPlant(QUAD, kick), QuadrotorPlant(QUAD, kick)
    fallbacks = []
    for _ in range(300):
        torques = []
        for controller, plant in zip((hard, soft), plants):
            torque, info = controller.step(plant.state, CASE2)
            plant.step(torque, 0.01)
            torques.append(torque)
        fallbacks.append(info.fallback_used)  # the soft one's: never
        np.testing.assert_allclose(torques[0], torques[1], atol=1e-6)
    assert 0 < hard.failures < 10 and not any(fallbacks)
    np.testing.assert_allclose(plants[0].state, plants[1].state, atol=1e-6)
    assert np.all(np.abs(plants[0].state[3:]) <= 1.5)
    assert abs(plants[0].state[1] - CASE2[1]) < 0.01  # pitch settled (roll/yaw: LMPC slower)


def follow_predictions(controller, reset_at=(), steps=300, reference=(0.3, 0.2, 0.0)):
    """
    Run a plant that takes the predicted attitude and rates; return the final error.

    An autopilot tracking the attitude and rate targets does that (the bridge's
    end-to-end peer). ``reset_at``: steps before which the controller is restarted.
    """
    x = np.zeros(6)
    for k in range(steps):
        if k in reset_at:
            controller.reset()  # what the node does when the state returns after a gap
        _, info = controller.step(x, reference)
        x = np.concatenate((info.predicted_attitude, info.predicted_rates))
    return np.max(np.abs(x[:3] - np.asarray(reference)))


@pytest.mark.parametrize('name', ['flmpc', 'lmpc'])
@pytest.mark.parametrize('reset_at', [(5,), (10,), (20,), (10, 20, 30)])
def test_a_restart_mid_manoeuvre_leaves_no_offset(name, reset_at):
    """
    A restart while the rates are not zero: the loop still converges, as without one.

    Before, a first step took z[k-1] = z[k], which the velocity form reads as a
    disturbance wherever the rates are not zero; a plant that follows the predictions
    kept it for good (FLMPC: offsets of 0.20, 0.16, 0.08 and 0.17 rad for these resets).
    The reference is the same loop without a restart.
    """
    assert follow_predictions(build(name)) < 1e-3
    assert follow_predictions(build(name), reset_at) < 1e-3


@pytest.mark.parametrize('name', ['flmpc', 'lmpc'])
def test_first_step_takes_the_state_one_zero_torque_period_back(name):
    """z[k-1] on a first step satisfies the model: A_d z[k-1] + B_d v_zero-torque = z[k]."""
    controller = build(name)
    state = np.array([0.2, -0.3, 0.4, 1.1, -0.7, 0.5])
    current, _ = controller._linearize(*controller._prepare(state, CASE2))
    before = controller._state_before(current)
    held = controller._zero_torque_input(current)
    np.testing.assert_allclose(np.linalg.inv(controller._ad_inverse) @ before
                               + controller._bd @ held, current, atol=1e-12)


def test_yaw_is_tracked_the_short_way_across_pi():
    """
    A yaw reference of -3.0 from yaw +3.0 is reached by turning +0.28 rad, not -6 rad.

    A measured yaw jumping from +pi to -pi does not upset the velocity form either.
    """
    controller = build('flmpc')
    plant = QuadrotorPlant(QUAD, [0, 0, 3.0, 0, 0, 0])
    for _ in range(300):
        state = plant.state
        state[2] = (state[2] + np.pi) % (2 * np.pi) - np.pi  # as a quaternion would give it
        torque, _ = controller.step(state, [0.0, 0.0, -3.0])
        plant.step(torque, 0.01)
    assert abs(plant.state[2] - (2 * np.pi - 3.0)) < 0.01


@pytest.mark.parametrize('name, overrides, workspace', [
    ('flmpc', {}, False), ('ampc', {}, False),  # H or A change: one daqp.solve per step
    ('flmpc', {'constraint_mode': 'paper'}, True), ('lmpc', {}, True)])  # a daqp.Model
def test_daqp_failure_falls_back_and_recovers(name, overrides, workspace):
    """DAQP with an iteration limit of 1 fails on the case-2 start; the fallback holds."""
    controller = build(name, solver='daqp', **{'daqp.iter_limit': 1}, **overrides)
    assert (controller.qp.model is not None) == workspace
    plant = QuadrotorPlant(QUAD)
    torque, info = controller.step(plant.state, CASE2)
    assert info.fallback_used and 'daqp exit' in info.status
    assert np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= controller.torque_max)
    assert controller.failures == 1
    controller.qp.iteration_limit = 1000
    plant.step(torque, 0.01)
    torque, info = controller.step(plant.state, CASE2)
    assert not info.fallback_used and controller.failures == 1


@pytest.mark.parametrize('solver', ['osqp', 'daqp'])
@pytest.mark.parametrize('name', ['flmpc', 'lmpc', 'ampc'])
def test_absurd_finite_state_falls_back_without_nan(name, solver):
    """A finite but absurd state (1e200 rad/s) gives a zero/bounded torque, no exception."""
    controller = build(name, solver=solver)
    with np.errstate(all='ignore'):
        torque, info = controller.step([0.1, 0.2, 0.3, 1e200, -1e200, 1e200], CASE2)
    assert np.all(np.isfinite(torque)) and np.all(np.abs(torque) <= controller.torque_max)
    assert info.fallback_used and controller.failures == 1
    assert np.all(np.isfinite(info.predicted_attitude))
    assert np.all(np.abs(info.predicted_rates) <= controller.rate_max)
    torque, info = controller.step(np.zeros(6), CASE2)  # and it recovers at once
    assert not info.fallback_used
