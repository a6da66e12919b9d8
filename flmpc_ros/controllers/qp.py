"""
A persistent OSQP problem whose sparsity is fixed at set-up.

The MPC controllers build their matrices densely (they are small) and hand the
values at fixed structural positions to OSQP, which is set up once. Per step
only q, l, u and, where the model changes, the values of P and A are updated,
and the solver is warm-started from its previous solution.
"""

import time

import numpy as np
import osqp
from scipy import sparse

INFINITY = 1e30  # OSQP treats |bounds| >= 1e30 as infinite
_SOLVED = (osqp.SolverStatus.OSQP_SOLVED,)


class FixedPattern:
    """The structural non-zeros of a matrix, in CSC order."""

    def __init__(self, mask: np.ndarray):
        rows, cols = np.nonzero(mask)
        order = np.lexsort((rows, cols))  # column-major, as CSC stores them
        self.rows, self.cols = rows[order], cols[order]
        self.shape = mask.shape

    def csc(self, dense: np.ndarray) -> sparse.csc_matrix:
        matrix = sparse.csc_matrix((self.values(dense), (self.rows, self.cols)), shape=self.shape)
        matrix.sort_indices()
        return matrix

    def values(self, dense: np.ndarray) -> np.ndarray:
        return dense[self.rows, self.cols]


class QPResult:
    """What one solve returned."""

    __slots__ = ('x', 'y', 'status', 'ok', 'iterations', 'solve_time_s')

    def __init__(self, x, y, status, ok, iterations, solve_time_s):
        self.x, self.y, self.status, self.ok = x, y, status, ok
        self.iterations, self.solve_time_s = iterations, solve_time_s


class PersistentQP:
    """min 1/2 y'Py + q'y  s.t.  l <= A y <= u, with the patterns of P and A fixed."""

    def __init__(self, p_dense, p_mask, a_dense, a_mask, q, lower, upper, solver_settings):
        self.p_pattern = FixedPattern(np.triu(p_mask))
        self.a_pattern = FixedPattern(a_mask)
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=self.p_pattern.csc(np.triu(p_dense)), q=q, A=self.a_pattern.csc(a_dense),
            l=lower, u=upper, **solver_settings)

    def update(self, q=None, lower=None, upper=None, p_dense=None, a_dense=None):
        changes = {}
        if q is not None:
            changes['q'] = q
        if lower is not None:
            changes['l'] = lower
        if upper is not None:
            changes['u'] = upper
        if p_dense is not None:
            changes['Px'] = self.p_pattern.values(p_dense)
        if a_dense is not None:
            changes['Ax'] = self.a_pattern.values(a_dense)
        self.solver.update(**changes)

    def solve(self) -> QPResult:
        start = time.perf_counter()
        result = self.solver.solve(raise_error=False)
        elapsed = time.perf_counter() - start
        info = result.info
        x = result.x
        ok = info.status_val in _SOLVED and x is not None and bool(np.all(np.isfinite(x)))
        return QPResult(x, result.y, str(info.status), ok, int(info.iter), elapsed)


def osqp_settings(settings) -> dict:
    """Return the OSQP options taken from the controller Settings."""
    return {
        'eps_abs': settings['osqp.eps_abs'],
        'eps_rel': settings['osqp.eps_rel'],
        'max_iter': settings['osqp.max_iter'],
        'warm_starting': settings['osqp.warm_start'],
        'polishing': settings['osqp.polish'],
        'verbose': False,
    }


DAQP_OPTIMAL = (1,)  # DAQP exit flag 1: optimal (2 would be 'soft optimal', unused here)


class DenseActiveSetQP:
    """
    The same problem for DAQP, a dual active-set solver for small dense QPs.

    Nothing is factorised ahead, so a changing A costs nothing extra; the active
    set of the last solution warm-starts the next one (DAQP's ``sense`` flags).
    """

    def __init__(self, p_dense, q, a_dense, lower, upper, iteration_limit: int):
        try:
            import daqp
        except ImportError as error:
            raise ValueError('solver daqp needs the daqp package (pip install daqp==0.11.0); '
                             'or set solver: osqp') from error
        self._solve = daqp.solve
        self.p_dense = np.ascontiguousarray(p_dense, dtype=float)
        self.a_dense = np.ascontiguousarray(a_dense, dtype=float)
        self.q, self.lower, self.upper = q, lower, upper
        self.sense = np.zeros(len(lower), dtype=np.int32)
        self.iteration_limit = int(iteration_limit)

    def update(self, q=None, lower=None, upper=None, p_dense=None, a_dense=None):
        if q is not None:
            self.q = q
        if lower is not None:
            self.lower = lower
        if upper is not None:
            self.upper = upper
        if p_dense is not None:
            self.p_dense = np.ascontiguousarray(p_dense)
        if a_dense is not None:
            self.a_dense = np.ascontiguousarray(a_dense)

    def solve(self) -> QPResult:
        start = time.perf_counter()
        x, _, flag, info = self._solve(self.p_dense, self.q, self.a_dense, self.upper,
                                       self.lower, self.sense, iter_limit=self.iteration_limit)
        elapsed = time.perf_counter() - start
        x, y = np.asarray(x), np.asarray(info['lam'])
        ok = flag in DAQP_OPTIMAL and bool(np.all(np.isfinite(x)))
        if ok:
            self.sense = (y != 0.0).astype(np.int32)  # warm start: last active set
        else:
            self.sense[:] = 0
        return QPResult(x, y, f'daqp exit {flag}' if not ok else 'solved', ok,
                        int(info['iterations']), elapsed)
