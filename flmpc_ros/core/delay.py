"""
Delay compensation: the state predicted from its stamp to when a torque acts.

A measured state is already old when the controller acts on it, and its torque acts
later still. Predicting the state over that delay with the plant model, through the
torques that were really sent meanwhile, keeps a controller tuned at Ts stable when
the delay nears Ts (docs/controller.md, "Delay compensation").
"""

import functools
import math

from flmpc_ros.core.model import (
    dynamics_coefficients, INPUT_SIZE, integrate_held, QuadrotorParams, STATE_SIZE)
import numpy as np

# RK4 at 5 ms substeps is already exact to the tests' tolerance against solve_ivp over a
# delay of a few ms (test_delay_compensation.py): the plant's 1 ms substep would only
# spend the controller's time
PREDICTION_MAX_SUBSTEP_S = 5e-3


def predict_state(params: QuadrotorParams, x, torque, horizon_s: float) -> np.ndarray:
    """
    Return the state ``horizon_s`` ahead of ``x`` with ``torque`` held (delay compensation).

    A measured state is already old when the controller acts on it, and its torque
    acts later still; predicting the state over that delay with the plant model is
    what keeps a controller tuned at Ts stable when the delay nears Ts.
    """
    return predict_state_through(params, x, [(0.0, torque)], horizon_s)


def predict_state_through(params: QuadrotorParams, x, schedule, horizon_s: float) -> np.ndarray:
    """
    Return the state ``horizon_s`` ahead of ``x``, each torque of ``schedule`` held in turn.

    ``schedule``: (offset_s, torque) pairs in time order, offsets from the time of ``x``;
    each torque acts from its offset until the next one's, the first from the start
    whatever its offset. This is delay compensation with the inputs that were really
    in effect: a state older than one period was followed by more than one command.
    """
    if len(schedule) == 0:
        raise ValueError('schedule needs at least one (offset_s, torque) pair')
    offsets = [float(offset) for offset, _ in schedule]
    if any(later < earlier for earlier, later in zip(offsets, offsets[1:])):
        raise ValueError(f'schedule offsets must not decrease, got {offsets}')
    if horizon_s <= 0.0:
        return np.asarray(x, dtype=float).copy()
    # plain floats and no plant object: this runs in every control cycle of the node
    state = [float(v) for v in x]
    if len(state) != STATE_SIZE or not all(map(math.isfinite, state)):
        raise ValueError(f'state must be 6 finite numbers (phi, theta, psi, p, q, r), '
                         f'got {x!r}')
    coefficients, elapsed = _coefficients(params.ixx, params.iyy, params.izz), 0.0
    for index, (_, torque) in enumerate(schedule):
        until = min(offsets[index + 1] if index + 1 < len(offsets) else horizon_s, horizon_s)
        if until > elapsed:
            held = [float(v) for v in torque]
            if len(held) != INPUT_SIZE or not all(map(math.isfinite, held)):
                raise ValueError(f'torque must be 3 finite numbers in N*m, got {torque!r}')
            state = integrate_held(state, held, coefficients, until - elapsed,
                                   PREDICTION_MAX_SUBSTEP_S)
            elapsed = until
    return np.array(state)


@functools.lru_cache(maxsize=8)
def _coefficients(ixx: float, iyy: float, izz: float):
    return dynamics_coefficients((ixx, iyy, izz))


def torques_in_effect(sent, since_ns: int, delay_ns: int = 0) -> list:
    """
    Return the schedule for ``predict_state_through`` from torques sent at known times.

    ``sent``: (time_ns, torque) pairs in time order; each torque acts ``delay_ns`` after
    it was sent. The first pair is the torque in effect at ``since_ns`` (zero if none
    was sent before), then every later one with its offset in seconds. A state older
    than a control period was followed by more than one command: holding only the last
    one over the state's whole age lost the vehicle at ages of 5-25 ms (docs/controller.md).
    """
    later = []
    for sent_ns, torque in reversed(sent):
        offset_s = (sent_ns + delay_ns - since_ns) * 1e-9
        if offset_s <= 0.0:
            return [(0.0, torque)] + later[::-1]
        later.append((offset_s, torque))
    return [(0.0, np.zeros(INPUT_SIZE))] + later[::-1]
