"""
The two QP backends of the MPC controllers, behind one ``update``/``solve`` shape.

- ``DenseActiveSetQP`` (``solver: daqp``, the default): DAQP's dual active-set method
  on the dense problem, which at these sizes (30 variables) needs no sparsity at all;
  it is warm-started from the previous step's active set.
- ``PersistentQP`` (``solver: osqp``): an OSQP problem whose sparsity is fixed at
  set-up. The controllers build their matrices densely and hand the values at fixed
  structural positions to OSQP; per step only q, l, u and, where the model changes,
  the values of P and A are updated, and the solver is warm-started.

Both return a ``QPResult``; docs/controller.md compares them.
"""

import math
import time

from flmpc_ros.core.compiled import kernel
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
        """Return the pattern's entries of ``dense`` in CSC order (a new array)."""
        out = np.empty(self.rows.size)
        gather_kernel(dense, self.rows, self.cols, out)
        return out


@kernel
def gather_kernel(dense, rows, cols, out):
    """Write dense[rows[k], cols[k]] into out[k] (numpy's fancy indexing, without its overhead)."""
    for k in range(rows.size):
        out[k] = dense[rows[k], cols[k]]


class QPResult:
    """What one solve returned."""

    __slots__ = ('x', 'y', 'status', 'ok', 'iterations', 'step_time_s')

    def __init__(self, x, y, status, ok, iterations, step_time_s):
        self.x, self.y, self.status, self.ok = x, y, status, ok
        self.iterations, self.step_time_s = iterations, step_time_s


class PersistentQP:
    """min 1/2 y'Py + q'y  s.t.  l <= A y <= u, with the patterns of P and A fixed."""

    def __init__(self, p_dense, p_mask, a_dense, a_mask, q, lower, upper, solver_settings):
        self.p_pattern = FixedPattern(np.triu(p_mask))
        self.a_pattern = FixedPattern(a_mask)
        # a dual below the absolute tolerance is zero to this solver's accuracy
        self.dual_zero = solver_settings['eps_abs']
        self.solver = osqp.OSQP()
        self.solver.setup(
            P=self.p_pattern.csc(np.triu(p_dense)), q=q, A=self.a_pattern.csc(a_dense),
            l=lower, u=upper, **solver_settings)
        self._update_s = 0.0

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
        start = time.perf_counter()
        self.solver.update(**changes)  # a new P or A is factorised here
        self._update_s = time.perf_counter() - start

    def solve(self) -> QPResult:
        """Solve; the time reported includes the solver's own work in the last update."""
        start = time.perf_counter()
        result = self.solver.solve(raise_error=False)
        elapsed = time.perf_counter() - start + self._update_s
        self._update_s = 0.0
        info = result.info
        x = result.x
        ok = info.status_val in _SOLVED and x is not None and math.isfinite(x @ x)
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

    With fixed matrices (``matrices_change=False``: FLMPC's paper boxes, LMPC) one
    ``daqp.Model`` workspace is set up once, H factorised and A transformed there; a
    step updates q and the bounds, and the workspace's last working set warm-starts
    the next solve. Where H or A change every step (FLMPC's exact constraints, AMPC)
    each step is one ``daqp.solve`` call, warm-started from the last active set
    (``sense``): on case 2 a ``Model.update`` with a new A costs more than the whole
    one-shot solve (docs/performance.md).
    """

    def __init__(self, p_dense, q, a_dense, lower, upper, iteration_limit: int,
                 matrices_change: bool = True):
        try:
            import daqp
        except ImportError as error:
            raise ValueError('solver daqp needs the daqp package (pip install daqp==0.11.0); '
                             'or set solver: osqp') from error
        self.p_dense = np.ascontiguousarray(p_dense, dtype=float)
        self.a_dense = np.ascontiguousarray(a_dense, dtype=float)
        self.q, self.lower, self.upper = q, lower, upper
        self.sense = np.zeros(len(lower), dtype=np.int32)
        self.dual_zero = 0.0  # an active set: the dual of an inactive row is exactly 0
        self._solve_once = daqp.solve
        self.model = None
        if not matrices_change:
            self.model = daqp.Model()
            self.model.setup(self.p_dense, q, self.a_dense, upper, lower, self.sense.copy())
        self.iteration_limit = iteration_limit
        self._update_s = 0.0

    @property
    def iteration_limit(self) -> int:
        return self._iteration_limit

    @iteration_limit.setter
    def iteration_limit(self, limit: int):
        self._iteration_limit = int(limit)
        if self.model is not None:
            self.model.settings = {'iter_limit': self._iteration_limit}

    def update(self, q=None, lower=None, upper=None, p_dense=None, a_dense=None):
        if self.model is None:
            self._keep(q, lower, upper, p_dense, a_dense)
            return
        if p_dense is not None or a_dense is not None:
            raise ValueError('this DAQP problem was set up with fixed matrices '
                             '(matrices_change=False)')
        start = time.perf_counter()
        self.model.update(f=q, bupper=upper, blower=lower)
        self._update_s = time.perf_counter() - start

    def _keep(self, q, lower, upper, p_dense, a_dense):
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
        """Solve; the time reported includes the solver's own work in the last update."""
        start = time.perf_counter()
        if self.model is None:
            x, _, flag, info = self._solve_once(
                self.p_dense, self.q, self.a_dense, self.upper, self.lower, self.sense,
                iter_limit=self._iteration_limit)
        else:
            x, _, flag, info = self.model.solve()
        elapsed = time.perf_counter() - start + self._update_s
        self._update_s = 0.0
        y = info['lam']
        # the next one-shot solve starts from this active set (the workspace keeps its own)
        ok = flag in DAQP_OPTIMAL and solution_kernel(x, y, self.sense)
        if not ok:  # start the next solve from no active set
            self.sense[:] = 0
            if self.model is not None:
                self.model.update(sense=self.sense)
        return QPResult(x, y, f'daqp exit {flag}' if not ok else 'solved', ok,
                        int(info['iterations']), elapsed)


@kernel
def solution_kernel(x, y, sense):
    """
    Return whether x is a solution in numbers: x'x finite (an overflow is none either).

    Writes sense = 1 where the dual y is non-zero: DAQP's warm start, the active set.
    """
    total = 0.0
    for value in x:
        entry = float(value)  # a Python float overflows to inf without a numpy warning
        total += entry * entry
    for row in range(y.size):
        sense[row] = 1 if y[row] != 0.0 else 0
    return math.isfinite(total)
