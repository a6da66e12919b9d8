"""
flmpc-bench parts, the bounds: the least an MPC step could cost here, measured.

``bench_parts`` splits today's step into its pieces. The speed targets ask two more
questions those pieces cannot answer: how far could the step come down if no Python
were left in it, and what would its QP floor be then? This module measures:

- **DAQP's C entry** (``daqp_quadprog``), called from compiled code on the QP of
  every recorded step: the solve without its Python wrapper (``daqp.solve`` converts
  its arguments and builds its outputs and a dict at every call). A step that entered
  DAQP in C would be judged against this floor, not the wrapper's. Both are timed
  the same way here (repeated solves of each step's QP from that step's warm start),
  and each C solution is checked against the wrapper's.
- **The least a Python step costs**: the method call, its inputs copied as arrays,
  one compiled call that checks them and writes a torque, one ``StepInfo``: what any
  ``step(state, reference)`` does, whatever its work.
- For AMPC, the pieces of its re-linearisation (``bench_parts.ampc_linearisation``,
  with the pieces' own sampling): the affine model and the condensing (compiled;
  their arithmetic apart from the call) and the matrix exponential (scipy's ``expm``).

From these, the best step this design could reach (``best_case``): everything in one
compiled call that enters DAQP in C = the least Python step + today's compiled
arithmetic + the C solve. The structures below are DAQP 0.11.0's
(``csrc/include/types.h`` and ``api.h`` of its sdist); with another version, or
without numba, the C floor is not measured (the report says why).
"""

import ctypes
import math
import time

from flmpc_ros.core.compiled import COMPILED, kernel
from flmpc_ros.core.controllers.base import StepInfo
import numpy as np

DAQP_VERSION = '0.11.0'  # the version whose struct layouts are written out below
BATCHES, BATCH = 3, 20   # per QP: the fastest of 3 batches of 20 solves, per solve
AMPC_KERNELS = ('affine_model_kernel', 'condense_kernel')  # its re-linearisation


class DAQPProblem(ctypes.Structure):
    _fields_ = [('n', ctypes.c_int), ('m', ctypes.c_int), ('ms', ctypes.c_int),
                ('H', ctypes.c_void_p), ('f', ctypes.c_void_p), ('A', ctypes.c_void_p),
                ('bupper', ctypes.c_void_p), ('blower', ctypes.c_void_p),
                ('sense', ctypes.c_void_p), ('break_points', ctypes.c_void_p),
                ('nh', ctypes.c_int), ('problem_type', ctypes.c_int)]


class DAQPSettings(ctypes.Structure):
    _fields_ = ([(name, ctypes.c_double) for name in
                 ('primal_tol', 'dual_tol', 'zero_tol', 'pivot_tol', 'progress_tol')]
                + [('cycle_tol', ctypes.c_int), ('iter_limit', ctypes.c_int)]
                + [(name, ctypes.c_double) for name in
                   ('fval_bound', 'eps_prox', 'eta_prox', 'rho_soft', 'rel_subopt',
                    'abs_subopt', 'sing_tol', 'refactor_tol', 'time_limit', 'w_soft')]
                + [('eq_reduction', ctypes.c_int), ('presolve', ctypes.c_int)])


class DAQPResult(ctypes.Structure):
    _fields_ = [('x', ctypes.c_void_p), ('lam', ctypes.c_void_p), ('fval', ctypes.c_double),
                ('soft_slack', ctypes.c_double), ('exitflag', ctypes.c_int),
                ('iter', ctypes.c_int), ('nodes', ctypes.c_int),
                ('solve_time', ctypes.c_double), ('setup_time', ctypes.c_double)]


def c_entry_unavailable():
    """Return why DAQP's C entry cannot be measured here, or None."""
    try:
        import daqp
    except ImportError:
        return 'daqp is not installed'
    version = getattr(daqp, '__version__', None)
    if version is None:
        from importlib.metadata import version as installed_version
        version = installed_version('daqp')
    if version != DAQP_VERSION:
        return f'daqp {version}: the struct layouts here are those of {DAQP_VERSION}'
    if not COMPILED:
        return 'numba is off: a solve called from Python would time ctypes, not DAQP'
    if ctypes.sizeof(ctypes.c_void_p) != 8:
        return 'not a 64-bit platform: the pointers are passed as 64-bit integers'
    return None


class CEntryQP:
    """
    One QP's buffers wired to DAQP's structures, solved by ``daqp_quadprog`` in C.

    ``daqp_quadprog`` is what ``daqp.solve`` calls: set-up (Cholesky of H, M = A R^-1),
    solve, free. The compiled loop that calls it takes the structures' addresses as
    64-bit integers, which the x86-64 and AArch64 calling conventions pass exactly as
    pointers.
    """

    def __init__(self, n, m, iteration_limit):
        import daqp
        import numba
        library = ctypes.CDLL(daqp.__file__)  # the extension exports DAQP's C symbols
        library.daqp_default_settings.argtypes = [ctypes.c_void_p]
        quadprog = library.daqp_quadprog
        quadprog.argtypes, quadprog.restype = [ctypes.c_int64] * 3, None
        self.h, self.a = np.zeros((n, n)), np.zeros((m, n))
        self.f, self.upper, self.lower = np.zeros(n), np.zeros(m), np.zeros(m)
        self.sense, self.warm_start = np.zeros(m, np.intc), np.zeros(m, np.intc)
        self.x, self.lam = np.zeros(n), np.zeros(m)
        self.problem = DAQPProblem(n, m, 0, *(array.ctypes.data for array in (
            self.h, self.f, self.a, self.upper, self.lower, self.sense)), None, 0, 0)
        self.settings = DAQPSettings()
        library.daqp_default_settings(ctypes.byref(self.settings))
        self.settings.iter_limit = iteration_limit
        self.result = DAQPResult(self.x.ctypes.data, self.lam.ctypes.data)
        self._addresses = tuple(ctypes.addressof(item) for item in
                                (self.result, self.problem, self.settings))

        @numba.njit(nogil=True)  # not cached: the entry's address is this process's
        def solve_repeatedly(result, problem, settings, sense, warm_start, repeats):
            for _ in range(repeats):
                sense[:] = warm_start  # every solve starts from the step's own warm start
                quadprog(result, problem, settings)

        self._solve_repeatedly = solve_repeatedly

    def load(self, recorded):
        """Copy one recorded QP (H, f, A, upper, lower, warm start) into the buffers."""
        for buffer, values in zip((self.h, self.f, self.a, self.upper, self.lower,
                                   self.warm_start), recorded):
            buffer[...] = values

    def solve(self, repeats=1):
        self._solve_repeatedly(*self._addresses, self.sense, self.warm_start, repeats)
        return self.x, self.result.exitflag


def recorded_qps(controller, states, references):
    """Replay the states; return every step's QP as the one-shot DAQP solve received it."""
    qp = controller.qp
    if getattr(qp, 'model', True) is not None:
        raise ValueError(f'{controller.name}: not a one-shot DAQP problem (solver: daqp, '
                         'matrices that change each step)')
    solve, recorded = qp.solve, []

    def recording_solve():
        recorded.append(tuple(np.array(item) for item in (
            qp.p_dense, qp.q, qp.a_dense, qp.upper, qp.lower, qp.sense)))
        return solve()

    qp.solve = recording_solve
    try:
        for state, reference in zip(states, references):
            controller.step(state, reference)
    finally:
        del qp.solve
    return recorded


def solve_floors(recorded, iteration_limit):
    """
    Time DAQP's solves of the recorded QPs, by its Python wrapper and by its C entry.

    Returns the medians (us) of both and their largest difference in x, or the reason
    the C entry is not measured.
    """
    import daqp
    reason = c_entry_unavailable()
    entry = None if reason else CEntryQP(*recorded[0][2].shape[::-1], iteration_limit)
    wrapper_times, entry_times, difference = [], [], 0.0
    for h, f, a, upper, lower, warm_start in recorded:
        def wrapper_solves(repeats):
            for _ in range(repeats):
                sense = warm_start.copy()  # as the controller hands it: a warm start
                x, *_ = daqp.solve(h, f, a, upper, lower, sense, iter_limit=iteration_limit)
            return x
        x_wrapper = wrapper_solves(1)
        wrapper_times.append(_fastest_batch(wrapper_solves))
        if entry is not None:
            entry.load((h, f, a, upper, lower, warm_start))
            x_entry, _ = entry.solve()
            difference = max(difference, float(np.max(np.abs(x_entry - x_wrapper))))
            entry_times.append(_fastest_batch(entry.solve))
    report = {'wrapper': float(np.median(wrapper_times)) * 1e6}
    if entry is None:
        report['c entry unavailable'] = reason
    else:
        report['c entry'] = float(np.median(entry_times)) * 1e6
        report['c entry vs wrapper, largest |dx|'] = difference
    return report


def _fastest_batch(solve_repeatedly):
    """Return the per-call time of the fastest of BATCHES batches of BATCH calls."""
    fastest = math.inf
    for _ in range(BATCHES):
        start = time.perf_counter()
        solve_repeatedly(BATCH)
        fastest = min(fastest, time.perf_counter() - start)
    return fastest / BATCH


@kernel
def least_step_kernel(state, reference, torque):
    """Check the inputs are finite and write a torque: a stand-in for the whole step's work."""
    total = 0.0
    for value in state:
        total += value
    for value in reference:
        total += value
    torque[:] = 0.0
    return math.isfinite(total)


class LeastStep:
    """What every Python ``step(state, reference) -> (torque, StepInfo)`` does."""

    def __init__(self):
        self._attitude, self._rates = np.zeros(3), np.zeros(3)

    def step(self, state, reference):
        start = time.perf_counter()
        x = np.array(state, dtype=float)  # a copy, as the controllers take
        ref = np.array(reference, dtype=float)
        if x.shape != (6,) or ref.shape != (3,):
            raise ValueError('state must have 6 entries and reference 3')
        torque = np.empty(3)
        if not least_step_kernel(x, ref, torque):
            raise ValueError('state or reference has a non-finite entry')
        info = StepInfo(qp_time_s=0.0, status='solved', iterations=0, active_constraints=0,
                        fallback_used=False, guard_active=False,
                        predicted_attitude=self._attitude, predicted_rates=self._rates,
                        cost=0.0)
        info.step_time_s = time.perf_counter() - start
        return torque, info


def least_step_time(states, references):
    """Return the median (us) of ``LeastStep.step``, timed as the bench times a step."""
    stepper, times = LeastStep(), []
    stepper.step(states[0], references[0])  # compiled before the clock runs
    for state, reference in zip(states, references):
        start = time.perf_counter()
        stepper.step(state, reference)
        times.append(time.perf_counter() - start)
    return float(np.median(times)) * 1e6


def best_case(least_step, arithmetic, solve):
    """Return the best step with no Python but the call itself (us)."""
    return least_step + arithmetic + solve
