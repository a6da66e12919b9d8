"""
Optional compilation of the per-step kernels with numba.

A control step evaluates a few dozen small expressions; in numpy or plain Python
each one pays the interpreter's fixed overhead whatever its size, so the step's
time is that overhead, not arithmetic (docs/performance.md has the figures). The
loops below the ``kernel`` decorator are compiled by numba where it is installed
(cached on disk after the first run). Without numba, or with ``FLMPC_NO_JIT=1``,
the very same functions run as plain Python: slower, never different.

numba keys its on-disk cache on each kernel's own source file: after changing the
options below, clear it (``find flmpc_ros -name '*.nb[ic]' -delete``).

``shared`` marks a model formula (pure arithmetic on scalars) that kernels call:
it stays an ordinary Python function for every other caller (floats, numpy
arrays, CasADi symbols), so each equation is still written once.

``compiled_as(loops)`` gives a numpy function a second body, plain loops, that
kernels run instead: for a small matrix product numpy is the fast way from Python
and loops are the fast way compiled (no BLAS call, no new array), and each way is
slow in the other mode.
"""

import functools
import os

try:
    if os.environ.get('FLMPC_NO_JIT', '') not in ('', '0'):
        raise ImportError('disabled by FLMPC_NO_JIT')
    import numba
    from numba.extending import overload, register_jitable
except ImportError:
    numba = None

COMPILED = numba is not None


def kernel(function):
    """
    Compile ``function`` in nopython mode (cached), or return it unchanged.

    ``error_model='numpy'``: a division by zero gives inf or NaN, as in numpy, for the
    callers' finiteness checks to catch; a controller step never raises from arithmetic.
    """
    if numba is None:
        return function
    return numba.njit(cache=True, nogil=True, error_model='numpy')(function)


def shared(function):
    """Let kernels call ``function``; Python callers get the function itself."""
    if numba is None:
        return function
    return register_jitable(function)


def compiled_as(loops):
    """Let kernels run ``loops`` (same signature, same result) where they call the function."""
    def decorate(function):
        if numba is not None:
            @functools.wraps(loops)  # numba matches the typing function's signature to loops'
            def typing(*arguments):
                return loops
            overload(function)(typing)
        return function
    return decorate
