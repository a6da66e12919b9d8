"""The interface every attitude controller shares."""

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
import math

from flmpc_ros.core.model import STATE_SIZE
import numpy as np


@dataclass
class StepInfo:
    """What one control step did, beside the torque it returns."""

    step_time_s: float = 0.0           # wall time of the whole step (FL, mapping, QP, fallback)
    qp_time_s: float = 0.0             # the QP solver's own time (0 for non-QP controllers)
    status: str = 'solved'             # solver status text ('solved', 'fallback: ...', 'n/a')
    iterations: int = 0                # solver iterations
    active_constraints: int = 0        # constraint rows at a bound
    fallback_used: bool = False        # the QP failed: a fallback (soft-bound QP, shifted plan)
    # not even the soft-bound QP solved: the shifted previous plan (or a held output) flew
    no_solution: bool = False
    guard_active: bool = False         # the theta guard changed M/N this step
    # (phi, theta, psi) at k+1
    predicted_attitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # (p, q, r) at k+1
    predicted_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cost: float = 0.0                  # the MPC objective J at the solution (0 for cascaded)
    # the recovery supervisor (controllers/recovery.py): the law that produced this step
    # (the wrapped controller's name, or 'recovery'), its entries and time so far
    mode: str = 'nominal'
    recovery_entries: int = 0
    recovery_time_s: float = 0.0
    entered_recovery: bool = False     # this step entered recovery: the node warns once


def check_state_and_reference(state, reference):
    """Validate and convert the inputs of ``step``; ValueError names what is wrong."""
    x = np.array(state, dtype=float).reshape(-1)  # a copy: the caller's array stays as given
    if x.shape != (STATE_SIZE,):
        raise ValueError(
            f'state must have 6 entries (phi, theta, psi, p, q, r), got shape {x.shape}')
    if not _all_finite(x):
        raise ValueError(f'state has a non-finite entry: {x.tolist()}')
    ref = np.array(reference, dtype=float).reshape(-1)
    if ref.shape != (3,):
        raise ValueError(
            f'reference must have 3 entries (phi_r, theta_r, psi_r), got shape {ref.shape}')
    if not _all_finite(ref):
        raise ValueError(f'reference has a non-finite entry: {ref.tolist()}')
    return x, ref


def _all_finite(vector: np.ndarray) -> bool:
    # for six numbers, math on a list is cheaper than np.isfinite(...).all()
    return all(map(math.isfinite, vector.tolist()))


HALF_PI, TWO_PI = 0.5 * math.pi, 2.0 * math.pi


def canonical_attitude(phi: float, theta: float, psi: float, wrap_yaw: bool = True):
    """
    Return the same attitude's Z-Y-X angles with roll in [-pi, pi] and pitch in [-pi/2, pi/2].

    An attitude has no turn count: a plant integrating Euler rates, or an estimate kept
    continuous, may give roll and pitch any number of turns, and a pitch beyond +-90 deg
    is the attitude (phi + pi, pi - theta, psi + pi). Yaw is taken into [-pi, pi] too
    unless ``wrap_yaw`` is false (then it moves by pi where the pitch is mapped).
    Angles already in range come back unchanged, bit for bit.
    """
    if not -math.pi <= theta <= math.pi:
        theta = math.remainder(theta, TWO_PI)
    if theta > HALF_PI or theta < -HALF_PI:
        theta = math.copysign(math.pi, theta) - theta
        phi, psi = phi + math.pi, psi + math.pi
    if not -math.pi <= phi <= math.pi:
        phi = math.remainder(phi, TWO_PI)
    if wrap_yaw and not -math.pi <= psi <= math.pi:
        psi = math.remainder(psi, TWO_PI)
    return phi, theta, psi


def wrap_yaw_reference(yaw: float, yaw_ref: float) -> float:
    """Return the yaw reference moved by whole turns to lie within pi of the current yaw."""
    return yaw + (yaw_ref - yaw + math.pi) % (2.0 * math.pi) - math.pi


class AttitudeController(ABC):
    """
    ``step(state, reference) -> (torque, StepInfo)``; ``reset()`` clears memory.

    state: plant state (phi, theta, psi, p, q, r) in rad and rad/s, NED/FRD, Z-Y-X.
    reference: (phi_r, theta_r, psi_r) in rad. torque: (U1, U2, U3) in N*m, always
    finite and within [torque_min, torque_max].
    """

    name = 'base'

    def __init__(self, settings, quad):
        self.settings = settings
        self.quad = quad
        self.torque_min = settings['torque_min']
        self.torque_max = settings['torque_max']
        self.failures = 0
        self._yaw_unwrapped = None
        self._yaw_wrap = bool(settings['yaw_wrap'])

    @abstractmethod
    def step(self, state, reference):
        """Compute the torque for this control period."""

    @abstractmethod
    def reset(self):
        """Forget v[k-1], z[k-1], integrators and warm starts."""

    def estimator_report(self) -> dict:
        """Return the model-error estimate and its state (docs/estimator.md); none here."""
        return {'estimator': 'none'}

    def reset_estimator(self):
        """Return the model-error estimate to the nominal model (nothing to do here)."""

    def _prepare(self, state, reference):
        x, ref = check_state_and_reference(state, reference)
        # the measured attitude without turns, so that a spin is never unwound: roll and
        # pitch canonical, yaw too before it is made continuous below
        phi, theta, psi = x[0], x[1], x[2]
        canonical = canonical_attitude(phi, theta, psi, self._yaw_wrap)
        if canonical != (phi, theta, psi):
            x[0], x[1], x[2] = canonical
        if self._yaw_wrap:
            # yaw measured in (-pi, pi] jumps by 2 pi; keep it continuous, and chase the
            # reference the shortest way round
            yaw = float(x[2])
            if self._yaw_unwrapped is not None:
                yaw = wrap_yaw_reference(self._yaw_unwrapped, yaw)
            x[2] = self._yaw_unwrapped = yaw
            ref[2] = wrap_yaw_reference(yaw, float(ref[2]))
        return x, ref
