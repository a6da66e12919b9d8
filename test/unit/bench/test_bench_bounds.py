"""flmpc-bench parts' bounds: DAQP's C entry solves as daqp.solve does; the replays are true."""

from flmpc_ros.bench import bounds as bench_bounds, parts as bench_parts
from flmpc_ros.bench.replay import build
from flmpc_ros.core.config import load_controller_settings, load_quadrotor_params
from flmpc_ros.core.controllers import mpc
from flmpc_ros.core.model import QuadrotorPlant
import numpy as np
import osqp
import pytest
from scipy import sparse

QUAD = load_quadrotor_params()
SETTINGS = load_controller_settings()
needs_c_entry = pytest.mark.skipif(bench_bounds.c_entry_unavailable() is not None,
                                   reason=str(bench_bounds.c_entry_unavailable()))


def _closed_loop_states(name, steps=30):
    """States of a short closed loop under the named controller, with their reference."""
    plant, states = QuadrotorPlant(QUAD), []
    reference = np.array([0.2, 0.8, 1.3])
    controller = build(name, SETTINGS, QUAD)
    for _ in range(steps):
        states.append(plant.state.copy())
        torque, _ = controller.step(plant.state, reference)
        plant.step(torque, SETTINGS['ts'])
    return states, [reference] * steps


def _random_qp(seed, n=12, m=30):
    """Return a strictly convex QP whose rows bind: min 1/2 y'Hy + f'y, lower <= Ay <= upper."""
    rng = np.random.default_rng(seed)
    root = rng.normal(size=(n, n))
    h = root @ root.T + n * np.eye(n)
    f = rng.normal(size=n) * 20.0
    a = rng.normal(size=(m, n))
    upper, lower = rng.uniform(0.1, 1.0, m), -rng.uniform(0.1, 1.0, m)
    return h, f, a, upper, lower, np.zeros(m, np.intc)


def _osqp_solution(h, f, a, upper, lower):
    solver = osqp.OSQP()
    solver.setup(P=sparse.csc_matrix(np.triu(h)), q=f, A=sparse.csc_matrix(a), l=lower,
                 u=upper, eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polishing=True,
                 verbose=False)
    return solver.solve(raise_error=False).x


@needs_c_entry
@pytest.mark.parametrize('seed', range(5))
def test_the_c_entry_solves_the_qp_as_the_wrapper_and_a_second_solver_do(seed):
    import daqp
    qp = _random_qp(seed)
    entry = bench_bounds.CEntryQP(qp[0].shape[0], qp[2].shape[0], iteration_limit=1000)
    entry.load(qp)
    x_entry, exitflag = entry.solve()
    x_wrapper, _, flag, _ = daqp.solve(*qp[:5], qp[5].copy(), iter_limit=1000)
    assert exitflag == flag == 1
    np.testing.assert_array_equal(x_entry, x_wrapper)
    np.testing.assert_allclose(x_entry, _osqp_solution(*qp[:5]), atol=1e-7)
    assert np.any(np.isclose(qp[2] @ x_entry, qp[3]) | np.isclose(qp[2] @ x_entry, qp[4]))


@needs_c_entry
def test_repeated_c_solves_start_each_from_the_recorded_warm_start():
    qp = _random_qp(7)
    entry = bench_bounds.CEntryQP(qp[0].shape[0], qp[2].shape[0], iteration_limit=1000)
    entry.load(qp)
    first = entry.solve()[0].copy()
    assert entry.solve(repeats=5)[0].tolist() == first.tolist()
    np.testing.assert_array_equal(entry.warm_start, qp[5])  # the warm start stays as loaded


@pytest.mark.parametrize('name', ['flmpc_exact', 'ampc'])
def test_recorded_qps_are_those_whose_solutions_the_controller_used(name):
    import daqp
    states, references = _closed_loop_states(name)
    recording, plain = build(name, SETTINGS, QUAD), build(name, SETTINGS, QUAD)
    recorded = bench_bounds.recorded_qps(recording, states, references)
    assert len(recorded) == len(states) and 'solve' not in vars(recording.qp)
    for (h, f, a, upper, lower, sense), state, reference in zip(recorded, states, references):
        plain.step(state, reference)
        x, *_ = daqp.solve(h, f, a, upper, lower, sense.copy(),
                           iter_limit=SETTINGS['daqp.iter_limit'])
        np.testing.assert_array_equal(x[:plain.n_dv], plain.plan)


def test_recording_refuses_a_workspace_set_up_once():
    paper = build('flmpc_paper', SETTINGS, QUAD)  # fixed matrices: a daqp.Model
    with pytest.raises(ValueError, match='one-shot'):
        bench_bounds.recorded_qps(paper, *_closed_loop_states('flmpc_paper', 2))


@needs_c_entry
def test_solve_floors_agree_with_the_wrapper_on_recorded_steps():
    states, references = _closed_loop_states('flmpc_exact', 12)
    recorded = bench_bounds.recorded_qps(build('flmpc_exact', SETTINGS, QUAD), states,
                                         references)
    floors = bench_bounds.solve_floors(recorded, SETTINGS['daqp.iter_limit'])
    assert floors['c entry vs wrapper, largest |dx|'] == 0.0
    assert floors['wrapper'] > 0 and floors['c entry'] > 0


def test_the_least_step_checks_its_inputs_and_answers_a_zero_torque():
    stepper = bench_bounds.LeastStep()
    torque, info = stepper.step(np.zeros(6), np.zeros(3))
    assert torque.tolist() == [0.0, 0.0, 0.0] and info.step_time_s > 0
    with pytest.raises(ValueError, match='non-finite'):
        stepper.step([0, 0, np.nan, 0, 0, 0], np.zeros(3))
    with pytest.raises(ValueError, match='6 entries'):
        stepper.step(np.zeros(5), np.zeros(3))


def test_ampc_linearisation_samples_calls_and_puts_the_functions_back():
    originals = (mpc.affine_model_kernel, mpc.condense_kernel, mpc.expm)
    states, references = _closed_loop_states('ampc', 12)
    timed, plain = build('ampc', SETTINGS, QUAD), build('ampc', SETTINGS, QUAD)

    def kernel_and_call(sampled):
        assert len(sampled) == 2  # steps 0 and 10 of 12
        return 2.0, 0.5

    report = bench_parts.ampc_linearisation(timed, states, references, kernel_and_call)
    assert (mpc.affine_model_kernel, mpc.condense_kernel, mpc.expm) == originals
    assert report['affine_model_kernel'] == report['condense_kernel'] == 1.5
    assert report['expm'] > 0
    for state, reference in zip(states, references):
        plain.step(state, reference)
    np.testing.assert_array_equal(timed.plan, plain.plan)
