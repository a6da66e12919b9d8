"""
Online estimate of what the model gets wrong: the rate-dynamics gain 1/I of each axis.

Per body axis i the plant obeys (eq. 2) omega_i' = sigma_i(omega) + b_i U_i + d_i with
b_i = 1/I_i and d_i an unknown angular acceleration (a torque disturbance d_i I_i). Over
one control period the torque U[k-1] is held (zero-order hold), so the mean angular
acceleration

    a_i[k] = (omega_i[k] - omega_i[k-1]) / Ts - sigma_i(omega_mid)

is linear in theta_i = (b_i, d_i) with the regressor phi_i = (U_i[k-1], 1). Each axis runs
recursive least squares in its Kalman-filter form (so that P_i is the covariance of the
estimate), with:

- a forgetting factor lambda applied along the excited directions only: d_i is
  forgotten at every sample, b_i only when |U_i[k-1]| carries information
  (``excitation`` of the torque bound), so that P does not wind up at hover;
- P bounded above by its prior P0 (the idea of the exponential forgetting and
  resetting algorithm, Salgado, Goodwin & Middleton 1988), finite whatever the input;
- covariance resetting on a detected change: an excited sample whose innovation
  exceeds ``change_threshold`` standard deviations resets P to P0, so that a payload
  is learnt from the next few samples, not over the forgetting window;
- a physical gate: a sample whose acceleration no torque within the bounds could have
  produced (a state stream that jumps) is rejected and counted, never learnt;
- projection: b_i is clipped to ``inertia_scale_range`` around the nominal model, d_i to
  ``disturbance_max``;
- the measurement-noise variance R learnt from the innovations (a clipped exponential
  average, floored), so that the uncertainty reflects the data the estimate is made of.

The estimate feeds the controllers' model (the inertia of the feedback linearization and
of the torque limits mapped to u = U / I), and its uncertainty the back-off of the rate
bounds (``rate_margin`` in docs/estimator.md). One compiled kernel does the whole step.
"""

import math

from flmpc_ros.core.compiled import kernel
from flmpc_ros.core.model import coupling_terms
import numpy as np

ESTIMATOR_KINDS = ('none', 'rls')
CONVERGED_RELATIVE_STD = 0.05  # sqrt(P_bb) / b below this (and learnt from data): converged
MAX_MARGIN_FRACTION = 0.25     # the estimate's back-off never takes more than this of a bound
GATE_FACTOR = 2.0              # reject accelerations beyond this times the largest possible
NOISE_AVERAGING = 0.1          # weight of a new innovation in the noise-variance average
NOISE_FLOOR_FRACTION = 0.05    # the learnt noise std never goes below this share of the prior
NOISE_CLIP = 4.0               # an innovation counts at most this many variances (outliers)

# columns of the per-axis table (3, N_COLUMNS)
(GAIN, DISTURBANCE, P_GG, P_GD, P_DD, PRIOR_GG, PRIOR_DD, GAIN_LOW, GAIN_HIGH,
 DISTURBANCE_MAX, ACCEL_MAX, EXCITATION, MARGIN_SCALE, MANUAL_MARGIN, MARGIN, INERTIA,
 PREV_RATE, PREV_TORQUE, FLAG, LEARNT) = range(20)
N_COLUMNS = 20
# entries of the tuning vector
TS, FORGETTING, THRESHOLD_SQ, NOISE_VAR, NOISE_FLOOR, MARGIN_SIGMAS = range(6)
# counters
SAMPLES, EXCITED, REJECTED_SAMPLES, CHANGES = range(4)
# sample flags per axis
NO_SAMPLE, UPDATED, NOT_EXCITED, REJECTED, CHANGE_DETECTED = range(5)


@kernel
def rls_axis_update(row, u, a, tuning):
    """Update one axis's row from the sample (u, a); return its flag (see the module)."""
    forgetting, threshold_sq, noise_var = tuning[FORGETTING], tuning[THRESHOLD_SQ], \
        tuning[NOISE_VAR]
    p00, p01, p11 = row[P_GG], row[P_GD], row[P_DD]
    excited = abs(u) >= row[EXCITATION]
    # forget along the excited directions only, never beyond the prior
    new00 = min(p00 / forgetting, row[PRIOR_GG]) if excited else p00
    new11 = min(p11 / forgetting, row[PRIOR_DD])
    p01 *= math.sqrt((new00 * new11) / (p00 * p11))
    p00, p11 = new00, new11
    error = a - (row[GAIN] * u + row[DISTURBANCE])
    explained = p00 * u * u + 2.0 * p01 * u + p11
    s = explained + noise_var
    flag = UPDATED if excited else NOT_EXCITED
    if excited and error * error > threshold_sq * s:
        p00, p01, p11 = row[PRIOR_GG], 0.0, row[PRIOR_DD]
        s = p00 * u * u + p11 + noise_var
        flag = CHANGE_DETECTED
    elif explained <= noise_var:
        # the noise variance, from innovations that the parameters' uncertainty does not
        # dominate (E e^2 = explained + R): an early, uncertain estimate would say R < 0
        sample = min(error * error, NOISE_CLIP * noise_var) - explained
        tuning[NOISE_VAR] = max(noise_var + NOISE_AVERAGING * (sample - noise_var),
                                tuning[NOISE_FLOOR])
    k0, k1 = (p00 * u + p01) / s, (p01 * u + p11) / s
    gain, disturbance = row[GAIN] + k0 * error, row[DISTURBANCE] + k1 * error
    p00, p01, p11 = (p00 - k0 * (p00 * u + p01), p01 - k0 * (p01 * u + p11),
                     p11 - k1 * (p01 * u + p11))
    # round-off must not leave P indefinite
    p00, p11 = max(p00, 1e-12 * row[PRIOR_GG]), max(p11, 1e-12 * row[PRIOR_DD])
    bound = math.sqrt(p00 * p11)
    row[P_GG], row[P_GD], row[P_DD] = p00, min(max(p01, -bound), bound), p11
    row[GAIN] = min(max(gain, row[GAIN_LOW]), row[GAIN_HIGH])
    row[DISTURBANCE] = min(max(disturbance, -row[DISTURBANCE_MAX]), row[DISTURBANCE_MAX])
    return flag


@kernel
def rescale_learnt(table, ratio):
    """
    Scale the covariance of the axes that learnt by ``ratio`` (the noise variance's change).

    Learnt from data, P is R (sum phi phi')^-1: a better estimate of R restates it (never
    beyond the prior).
    """
    if ratio == 1.0:
        return
    for axis in range(3):
        row = table[axis]
        if row[LEARNT] > 0.0:
            p00 = min(row[P_GG] * ratio, row[PRIOR_GG])
            p11 = min(row[P_DD] * ratio, row[PRIOR_DD])
            row[P_GD] *= math.sqrt((p00 * p11) / (row[P_GG] * row[P_DD]))
            row[P_GG], row[P_DD] = p00, p11


@kernel
def estimate_step_kernel(table, tuning, counters, x, have_sample, limits, scale_inputs, bounds,
                         inertia_used, m_prev, prev_input, correct_input):
    """
    Learn from the rates x[3:6] and write the estimated model into a controller, in place.

    With ``have_sample`` the pair (rates at k-1 and k, U[k-1] held between) updates each
    axis (``rls_axis_update``), unless its acceleration fails the physical gate. Then
    the model: ``limits`` (4, 3) = (U_min, U_max, omega_min, omega_max); ``bounds`` (4, 3)
    gets the input limits (mapped to u = U / I when ``scale_inputs``, FLMPC) and the rate
    bounds backed off by manual + margin_sigmas Ts sqrt(U_max^2 P_bb + R), at most a quarter of
    each. With ``correct_input`` v[k-1] = N + M U[k-1] / I is restated for the new inertia
    (v[k-1] += M[k-1] (U / I_new - U / I_used)); then I_used = I_new. Returns the
    coupling coefficients of eq. 2 for the new inertia.
    """
    rates = x[3:6]
    if have_sample:
        counters[SAMPLES] += 1.0
        noise_before = tuning[NOISE_VAR]
        mid0 = 0.5 * (rates[0] + table[0, PREV_RATE])
        mid1 = 0.5 * (rates[1] + table[1, PREV_RATE])
        mid2 = 0.5 * (rates[2] + table[2, PREV_RATE])
        ix, iy, iz = table[0, INERTIA], table[1, INERTIA], table[2, INERTIA]
        sigma = coupling_terms(mid0, mid1, mid2, ((iy - iz) / ix, (iz - ix) / iy,
                                                  (ix - iy) / iz))
        excited = False
        for axis in range(3):
            row = table[axis]
            u = row[PREV_TORQUE]
            a = (rates[axis] - row[PREV_RATE]) / tuning[TS] - sigma[axis]
            if not (math.isfinite(a) and math.isfinite(u)) or abs(a) > row[ACCEL_MAX]:
                row[FLAG] = REJECTED
                counters[REJECTED_SAMPLES] += 1.0
                continue
            flag = rls_axis_update(row, u, a, tuning)
            row[FLAG] = flag
            if flag != NOT_EXCITED:
                row[LEARNT] = 1.0
                excited = True
            if flag == CHANGE_DETECTED:
                counters[CHANGES] += 1.0
            row[INERTIA] = 1.0 / row[GAIN]
        if excited:
            counters[EXCITED] += 1.0
        rescale_learnt(table, tuning[NOISE_VAR] / noise_before)
    else:
        for axis in range(3):
            table[axis, FLAG] = NO_SAMPLE
    for axis in range(3):
        table[axis, PREV_RATE] = rates[axis]
    if correct_input:
        du0 = table[0, PREV_TORQUE] * (1.0 / table[0, INERTIA] - 1.0 / inertia_used[0])
        du1 = table[1, PREV_TORQUE] * (1.0 / table[1, INERTIA] - 1.0 / inertia_used[1])
        du2 = table[2, PREV_TORQUE] * (1.0 / table[2, INERTIA] - 1.0 / inertia_used[2])
        for r in range(3):
            prev_input[r] += m_prev[r, 0] * du0 + m_prev[r, 1] * du1 + m_prev[r, 2] * du2
    noise_var = tuning[NOISE_VAR]
    for axis in range(3):
        row = table[axis]
        inertia_used[axis] = row[INERTIA]
        if scale_inputs:
            bounds[0, axis] = limits[0, axis] / row[INERTIA]
            bounds[1, axis] = limits[1, axis] / row[INERTIA]
        spread = row[MARGIN_SCALE] * row[MARGIN_SCALE] * row[P_GG] + noise_var
        back = row[MANUAL_MARGIN] + tuning[MARGIN_SIGMAS] * tuning[TS] * math.sqrt(spread)
        # the estimate's share is capped; a larger back-off set by hand is the user's
        back = min(back, max(row[MANUAL_MARGIN],
                             MAX_MARGIN_FRACTION * min(-limits[2, axis], limits[3, axis])))
        row[MARGIN] = back
        bounds[2, axis] = limits[2, axis] + back
        bounds[3, axis] = limits[3, axis] - back
    ix, iy, iz = inertia_used[0], inertia_used[1], inertia_used[2]
    return (iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz


class InertiaEstimator:
    """
    Recursive least squares on 1/I and a disturbance per axis (see the module docstring).

    ``step_into(...)`` learns from the state measured now and the torque that ``hold``
    recorded one period earlier, and writes the model into a controller; ``inertia``
    reads the estimate. ``forget_sample()`` drops the pending sample (a restart, a gap),
    ``reset()`` returns to the prior.
    """

    def __init__(self, settings, quad):
        self.kind = settings['estimator']
        self.nominal = np.array(quad.inertia, dtype=float)
        gain = 1.0 / self.nominal
        scale_low, scale_high = settings['rls.inertia_scale_range']
        if not scale_low <= 1.0 <= scale_high:
            raise ValueError('rls.inertia_scale_range must hold 1 (the nominal model), got '
                             f'{[scale_low, scale_high]}')
        torque_abs = np.maximum(np.abs(settings['torque_min']), np.abs(settings['torque_max']))
        disturbance = np.maximum(settings['rls.disturbance_max'] * gain, 1e-9)
        self.table = np.zeros((3, N_COLUMNS))
        t = self.table
        t[:, PRIOR_GG] = (settings['rls.prior_std'] * gain) ** 2
        t[:, PRIOR_DD] = disturbance ** 2
        t[:, GAIN_LOW], t[:, GAIN_HIGH] = gain / scale_high, gain / scale_low
        t[:, DISTURBANCE_MAX] = disturbance
        # the largest |a| any torque within the bounds (and the disturbance) can give
        t[:, ACCEL_MAX] = GATE_FACTOR * (t[:, GAIN_HIGH] * torque_abs + disturbance)
        t[:, EXCITATION] = settings['rls.excitation'] * torque_abs
        t[:, MARGIN_SCALE] = torque_abs
        t[:, MANUAL_MARGIN] = settings['rate_margin']
        noise = settings['rls.accel_noise_std']
        self.tuning = np.zeros(6)
        self.tuning[TS] = settings['ts']
        self.tuning[FORGETTING] = settings['rls.forgetting']
        self.tuning[THRESHOLD_SQ] = settings['rls.change_threshold'] ** 2
        self.tuning[NOISE_FLOOR] = (NOISE_FLOOR_FRACTION * noise) ** 2
        self.tuning[MARGIN_SIGMAS] = settings['rls.margin_sigmas']
        self._noise_prior = noise ** 2
        self.counters = np.zeros(4)
        self.reset()

    def reset(self):
        """Return to the prior: the nominal model, no disturbance, covariance P0."""
        t = self.table
        t[:, GAIN], t[:, DISTURBANCE], t[:, INERTIA] = 1.0 / self.nominal, 0.0, self.nominal
        t[:, P_GG], t[:, P_GD], t[:, P_DD] = t[:, PRIOR_GG], 0.0, t[:, PRIOR_DD]
        t[:, PREV_RATE], t[:, PREV_TORQUE], t[:, FLAG], t[:, LEARNT] = 0.0, 0.0, NO_SAMPLE, 0.0
        self.tuning[NOISE_VAR] = self._noise_prior
        self.counters[:] = 0.0
        self.forget_sample()

    def forget_sample(self):
        """Drop the pending sample: the next state starts a new pair (a restart, a gap)."""
        self._have_rates = self._have_torque = False

    def hold(self, torque):
        """Record the torque that is applied from now until the next state."""
        self.table[:, PREV_TORQUE] = torque
        self._have_torque = True

    def step_into(self, x, limits, scale_inputs, bounds, inertia_used, m_prev, prev_input,
                  correct_input):
        """Learn from the state x and write the model (``estimate_step_kernel``)."""
        have_sample = self._have_rates and self._have_torque
        coupling = estimate_step_kernel(self.table, self.tuning, self.counters, x, have_sample,
                                        limits, scale_inputs, bounds, inertia_used, m_prev,
                                        prev_input, correct_input)
        self._have_rates, self._have_torque = True, False
        return coupling

    def update(self, x):
        """Learn from the state x alone (no controller to write into); return the flags."""
        limits = np.array([-np.ones(3), np.ones(3), -np.ones(3), np.ones(3)])
        self.step_into(np.asarray(x, dtype=float), limits, False, np.empty((4, 3)),
                       np.empty(3), np.zeros((3, 3)), np.zeros(3), False)
        return self.table[:, FLAG].astype(int)

    @property
    def inertia(self) -> np.ndarray:
        """Return the estimated inertia of each axis, kg*m^2 (a copy)."""
        return self.table[:, INERTIA].copy()

    @property
    def disturbance_torque(self) -> np.ndarray:
        """Return the estimated disturbance torque, N*m."""
        return self.table[:, DISTURBANCE] * self.table[:, INERTIA]

    @property
    def last_torque(self) -> np.ndarray:
        """Return the torque recorded by the last ``hold``."""
        return self.table[:, PREV_TORQUE].copy()

    def gain_std(self) -> np.ndarray:
        """Return the standard deviation of each 1/I estimate, 1/(kg*m^2)."""
        return np.sqrt(self.table[:, P_GG])

    def inertia_std(self) -> np.ndarray:
        """Return the (first-order) standard deviation of each inertia estimate, kg*m^2."""
        return self.gain_std() * self.table[:, INERTIA] ** 2

    def noise_std(self) -> float:
        """Return the learnt standard deviation of the measured angular acceleration."""
        return math.sqrt(self.tuning[NOISE_VAR])

    def converged(self) -> np.ndarray:
        """Return per axis whether data were learnt and the relative std is below 5 %."""
        relative = self.gain_std() / self.table[:, GAIN]
        return (self.table[:, LEARNT] > 0.0) & (relative < CONVERGED_RELATIVE_STD)

    def report(self) -> dict:
        """Return the estimate and its state as plain lists and numbers (diagnostics)."""
        return {
            'estimator': self.kind,
            'inertia': self.inertia.tolist(),
            'inertia_std': self.inertia_std().tolist(),
            'inertia_scale': (self.table[:, INERTIA] / self.nominal).tolist(),
            'disturbance_nm': self.disturbance_torque.tolist(),
            'accel_noise_std': self.noise_std(),
            'rate_margin': self.table[:, MARGIN].tolist(),
            'converged': self.converged().tolist(),
            'samples': int(self.counters[SAMPLES]),
            'excited_samples': int(self.counters[EXCITED]),
            'rejected_samples': int(self.counters[REJECTED_SAMPLES]),
            'changes_detected': int(self.counters[CHANGES]),
        }


def rate_bounds_with_margin(rate_min, rate_max, margin):
    """
    Return the rate bounds backed off by ``margin`` (rad/s per axis), as set.

    A back-off set by hand is what the user measured their rate loop to need (its peak
    gain, docs/autopilot_controller.md); settings refuse one that leaves no box
    (``check_controller_settings``).
    """
    return rate_min + margin, rate_max - margin
