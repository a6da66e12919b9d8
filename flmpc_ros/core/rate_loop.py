"""
The autopilot's rate loop as flmpc_rate predicts it, and its identification.

Per axis i the body rate follows the rate setpoint u_i through a dead time d_i and two
first-order lags (docs/autopilot_controller.md):

    x_i' = (u_i(t - d_i) - x_i) / tau2_i       (tau2_i = 0: x_i = u_i(t - d_i))
    omega_i' = (x_i - omega_i) / tau1_i        (tau1_i = 0: omega_i = x_i)

A second-order response with its own delay: it stands for PX4's 0.08 s roll/pitch loop
(gyro and D filters, motors) and its slow yaw loop (the yaw-torque low-pass in series with
the P loop) alike. ``RateLoopModel`` holds the per-axis vectors, ``time_to_63`` the time
the model's step response takes to 63 %, the figure a loop is named by.

Identification (``fit_rate_loop``): the model's response to the recorded setpoint,
held between samples, against the measured rate, by bounded least squares over
(tau1, tau2, d) per axis, from several starts; the fit quality is the normalized RMS
error and the parameters' standard deviations from the Jacobian. ``RateLoopIdentifier``
fits online, on a window of (setpoint, rate) pairs, a damped pair with a dipole and a
dead time (``OnlineModel``), the rigid body's gyroscopic coupling taken out of the pairs
(``without_coupling``), one solver iteration per control step (``StepwiseFit``), with the
same guards as the inertia estimator
(flmpc_ros.core.estimator): an excitation gate (the setpoint must move), bounds,
forgetting (the window, weighted towards the newest samples), non-finite samples dropped,
and an estimate used only once it is confident.
"""

from dataclasses import dataclass
import math

import numpy as np
from scipy.optimize import brentq, least_squares

STEP_LEVEL = 1.0 - math.exp(-1.0)
TAU_BOUNDS_S = (0.002, 2.0)        # a rate loop faster than 2 ms or slower than 2 s: no fit
DELAY_BOUNDS_S = (0.0, 0.2)
FIT_DT_S = 0.005                   # the fit resamples setpoint and rate on this grid
# online: the offline grid (a 10 ms one shortens a 80 ms loop's fit by about 5 %)
ONLINE_FIT_DT_S = FIT_DT_S
# per start, one iteration per control step (``StepwiseFit``): an axis's fit (four starts)
# within 1.2 s at 100 Hz, so all three axes within 8 s of a step behind a 0.6 s yaw loop;
# the 63 % time settles long before the cost stops falling in a valley (docs/history.md)
ONLINE_MAX_ITERATIONS = 30
ONLINE_FTOL = 1e-4
BURN_IN_S = 0.3                    # the start of a window that is not fitted (unknown lag state)
MODEL_UNCERTAINTY_FLOOR = 1.0      # a fit's 63 % time is never trusted closer than this


@dataclass(frozen=True)
class RateLoopModel:
    """Per-axis rate loop: lags tau1, tau2 and dead time delay (s, 3-vectors)."""

    tau1_s: tuple
    tau2_s: tuple = (0.0, 0.0, 0.0)
    delay_s: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for name in ('tau1_s', 'tau2_s', 'delay_s'):
            values = np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (3,))
            if not (np.all(np.isfinite(values)) and np.all(values >= 0.0)):
                raise ValueError(f'{name} must be 3 finite numbers >= 0 s, got {values!r}')
            object.__setattr__(self, name, tuple(float(v) for v in values))

    @property
    def first_order(self) -> bool:
        """Say whether the model is the one lag without dead time (the exact FL case)."""
        return not any(self.tau2_s) and not any(self.delay_s)

    def time_to_63(self) -> np.ndarray:
        """Return per axis the time the step response takes to reach 63 % (s)."""
        return np.array([step_time(t1, t2, d, STEP_LEVEL)
                         for t1, t2, d in zip(self.tau1_s, self.tau2_s, self.delay_s)])

    def as_dict(self) -> dict:
        return {'rate_loop_tau_s': list(self.tau1_s), 'rate_loop_tau2_s': list(self.tau2_s),
                'rate_loop_delay_s': list(self.delay_s)}


def step_response(t, tau1, tau2, delay=0.0):
    """Return the unit step response of d + two lags at times t (closed form)."""
    t = np.asarray(t, dtype=float)
    s = np.maximum(t - delay, 0.0)
    tau1, tau2 = max(tau1, tau2), min(tau1, tau2)
    if tau1 == 0.0:
        return np.where(t >= delay, 1.0, 0.0)
    if tau2 == 0.0:
        return 1.0 - np.exp(-s / tau1)
    if abs(tau1 - tau2) < 1e-9 * tau1:
        return 1.0 - (1.0 + s / tau1) * np.exp(-s / tau1)
    return 1.0 - (tau1 * np.exp(-s / tau1) - tau2 * np.exp(-s / tau2)) / (tau1 - tau2)


def step_time(tau1, tau2, delay, level=STEP_LEVEL) -> float:
    """Return the time at which the step response first reaches ``level``."""
    if tau1 == 0.0 and tau2 == 0.0:
        return float(delay)

    def short(s):
        return float(step_response(s, tau1, tau2, 0.0)) - level
    span = 20.0 * (tau1 + tau2)
    return float(delay + brentq(short, 0.0, span, xtol=1e-9))


def time_to_level(t, response, level=STEP_LEVEL):
    """Return the first time a normalized response reaches ``level`` (interpolated; inf: never)."""
    reached = np.flatnonzero(response >= level)
    if reached.size == 0:
        return math.inf
    i = reached[0]
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (t[i] - t[i - 1]) * (level - response[i - 1])
                 / (response[i] - response[i - 1]))


def axis_blocks(tau1, tau2, ts):
    """
    Return (a, b) of one axis over Ts with the lag input held: state (angle, rate, x).

    Exact ZOH: angle' = rate, rate' = (x - rate) / tau1, x' = (u - x) / tau2; a zero tau
    is the limit (the state follows its input within the period: rate = x, x = u).
    """
    from flmpc_ros.core.prediction import zoh
    if tau1 == 0.0 and tau2 == 0.0:
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), \
            np.array([ts, 1.0, 1.0])
    if tau2 == 0.0:
        a1 = math.exp(-ts / tau1)
        beta = tau1 * (1.0 - a1)
        return np.array([[1.0, beta, 0.0], [0.0, a1, 0.0], [0.0, 0.0, 0.0]]), \
            np.array([ts - beta, 1.0 - a1, 1.0])
    if tau1 == 0.0:   # the one lag is tau2: rate = x
        a2 = math.exp(-ts / tau2)
        beta = tau2 * (1.0 - a2)
        return np.array([[1.0, 0.0, beta], [0.0, 0.0, a2], [0.0, 0.0, a2]]), \
            np.array([ts - beta, 1.0 - a2, 1.0 - a2])
    a = np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / tau1, 1.0 / tau1], [0.0, 0.0, -1.0 / tau2]])
    b = np.array([[0.0], [0.0], [1.0 / tau2]])
    ad, bd = zoh(a, b, ts)
    return ad, bd[:, 0]


def extended_model(model: RateLoopModel, ts: float):
    """
    Return (Ad, Bd, delay_steps) of z = (phi, phi', theta, theta', psi, psi') extended.

    The state is z, then the three lag states x_i, then per axis its dead-time buffer
    (the commands of the last n_i periods, newest first; n_i = round(d_i / Ts)). The
    input is the Euler-rate command of this period.
    """
    steps = [int(round(d / ts)) for d in model.delay_s]
    n = 9 + sum(steps)
    ad, bd = np.zeros((n, n)), np.zeros((n, 3))
    offset = 9
    for axis in range(3):
        a, b = axis_blocks(model.tau1_s[axis], model.tau2_s[axis], ts)
        rows = [2 * axis, 2 * axis + 1, 6 + axis]
        ad[np.ix_(rows, rows)] = a
        if steps[axis] == 0:
            bd[rows, axis] = b
        else:
            buffer = list(range(offset, offset + steps[axis]))
            ad[rows, buffer[-1]] = b           # the oldest command acts now
            bd[buffer[0], axis] = 1.0          # this period's command enters the buffer
            for newer, older in zip(buffer[:-1], buffer[1:]):
                ad[older, newer] = 1.0
            offset += steps[axis]
        if model.tau1_s[axis] == 0.0 and model.tau2_s[axis] == 0.0:
            ad[rows[1], :], ad[rows[2], :] = 0.0, 0.0   # rate = x = the input in effect
    return ad, bd, steps


def lag_input(effect_times, commands, times, tau2, base):
    """
    Return x per axis at ``times`` (a number: (3,); an array: (n, 3)).

    The commands ((m, 3), effect times per axis ascending) through the lag tau2. Before
    the first effect time x is ``base`` (the measured rate: the command in effect then is
    unknown); each command is held until the next takes effect.
    """
    scalar = np.ndim(times) == 0
    times = np.atleast_1d(np.asarray(times, dtype=float))
    out = np.tile(np.asarray(base, dtype=float), (len(times), 1))
    if len(commands) == 0:
        return out[0] if scalar else out
    for axis in range(3):
        steps = np.diff(np.concatenate(([out[0, axis]], commands[:, axis])))
        elapsed = times[:, None] - effect_times[axis][None, :]        # (n, m)
        live = elapsed >= 0.0
        if tau2[axis] > 0.0:
            weights = np.where(live, -np.expm1(-np.maximum(elapsed, 0.0) / tau2[axis]), 0.0)
        else:
            weights = live.astype(float)
        out[:, axis] += weights @ steps
    return out[0] if scalar else out


# ----- identification ----------------------------------------------------------------------

def simulate_axis(t, setpoint, tau1, tau2, delay):
    """Return the model's rate at t (uniform grid) from rest at 0, the setpoint held."""
    # imported here: scipy.signal takes about 0.6 s to import, and only the fits use it,
    # so a node that never identifies (the default) does not pay it at every start
    from scipy.signal import lfilter
    dt = t[1] - t[0]
    delayed = np.interp(t - delay, t, setpoint, left=setpoint[0])

    def lag(signal, tau):
        if tau <= 0.0:
            return signal
        a = math.exp(-dt / tau)
        return lfilter([0.0, 1.0 - a], [1.0, -a], signal)
    return lag(lag(delayed, tau2), tau1)


@dataclass
class AxisFit:
    """One axis's identified loop: parameters, their std, and the fit's quality."""

    tau1_s: float
    tau2_s: float
    delay_s: float
    time_to_63_s: float
    std: tuple            # std of the fitted parameters from the Jacobian, s
    time_to_63_std_s: float
    nrmse: float          # RMS(measured - model) / RMS(measured - its mean)
    samples: int
    online: tuple = ()    # the online fit's OnlineModel parameters (offline: none)

    def relative_uncertainty(self) -> float:
        """Return the 63 % time's relative std."""
        return float(self.time_to_63_std_s / max(self.time_to_63_s, 1e-6))

    @property
    def params(self) -> tuple:
        """Return the fitted parameters, a start for the next fit."""
        return self.online or (self.tau1_s, self.tau2_s, self.delay_s)

    def planned(self) -> tuple:
        """
        Return (tau1, tau2, delay) for flmpc_rate, whose model is two lags and a delay.

        The online fit: its pair's lags (``OnlineModel.lags``) stretched in time (the dead
        time kept) until they reach 63 % when the whole fitted loop does; the offline fit
        as it is.
        """
        if not self.online:
            return self.tau1_s, self.tau2_s, self.delay_s
        lags_alone = step_time(self.tau1_s, self.tau2_s, 0.0)
        stretch = max(self.time_to_63_s - self.delay_s, 0.0) / max(lags_alone, 1e-9)
        return self.tau1_s * stretch, self.tau2_s * stretch, self.delay_s

    def peak_gain(self) -> float:
        """
        Return the fitted loop's peak gain: its step response's total variation.

        The L1 norm of the impulse response (``axis_peak_gain`` has the why): 1 for the
        lags alone (the offline fit), more for an online fit that overshoots.
        """
        return OnlineModel.peak_gain(self.online) if self.online else 1.0

    def as_dict(self) -> dict:
        online = dict(zip(OnlineModel.NAMES, self.online))
        return {'tau1_s': self.tau1_s, 'tau2_s': self.tau2_s, 'delay_s': self.delay_s,
                **online, 'peak_gain': self.peak_gain(),
                'time_to_63_s': self.time_to_63_s,
                'std_s': list(self.std), 'nrmse': self.nrmse, 'samples': self.samples,
                'relative_uncertainty': self.relative_uncertainty()}


def resample(t, values, dt=FIT_DT_S):
    """Return a uniform grid over t and the values held (previous sample) on it."""
    t = np.asarray(t, dtype=float)
    grid = np.arange(t[0], t[-1], dt)
    index = np.clip(np.searchsorted(t, grid, side='right') - 1, 0, len(t) - 1)
    return grid, np.asarray(values, dtype=float)[index]


def axis_data(t_sp, setpoint, t_rate, rate, weights_tau=None, dt=FIT_DT_S):
    """
    Return (grid, u, y, weights) of one axis on a uniform grid, or None if unusable.

    None: too few finite samples, or a setpoint that hardly moves (nothing to learn).
    ``weights_tau``: forgetting, the residual weights exp(-(t_end - t) / weights_tau).
    """
    t_sp, setpoint = np.asarray(t_sp, dtype=float), np.asarray(setpoint, dtype=float)
    t_rate, rate = np.asarray(t_rate, dtype=float), np.asarray(rate, dtype=float)
    ok_sp = np.isfinite(t_sp) & np.isfinite(setpoint)
    ok_rate = np.isfinite(t_rate) & np.isfinite(rate)
    t_sp, setpoint, t_rate, rate = t_sp[ok_sp], setpoint[ok_sp], t_rate[ok_rate], rate[ok_rate]
    if len(t_sp) < 2 or len(t_rate) < 20:
        return None
    start, end = max(t_sp[0], t_rate[0]), min(t_sp[-1], t_rate[-1])
    if end - start < 20 * dt:
        return None
    grid = np.arange(start, end, dt)
    index = np.clip(np.searchsorted(t_sp, grid, side='right') - 1, 0, len(t_sp) - 1)
    u = setpoint[index]
    y = np.interp(grid, t_rate, rate)
    if np.ptp(u) < 1e-3 or float(np.std(y)) < 1e-4:
        return None
    weights = np.ones_like(grid) if weights_tau is None else \
        np.sqrt(np.exp(-(grid[-1] - grid) / weights_tau))
    # the lags' state at the window's start is unknown: its first part only sets it up
    weights[grid < start + BURN_IN_S] = 0.0
    return grid, u, y, weights


def from_measured_start(data, simulate):
    """
    Return a model's rate on the data's grid, from the measured rate at its start.

    ``simulate(grid, input, delayed)``: the model's response from rest. The model is taken
    at rest at the first measured rate (its lags' state there is unknown; the window's
    first part only sets it up, ``BURN_IN_S``): the response to the setpoint's change, and
    the start's difference from the setpoint dying away as the model's own step does.
    """
    grid, u, y, _ = data
    response = simulate(grid, u - u[0], True)
    start = simulate(grid, np.full_like(grid, y[0] - u[0]), False)
    return u[0] + response + (y[0] - u[0]) - start


def axis_response(data, params):
    """Return the two lags' rate on the data's grid (``from_measured_start``)."""
    tau1, tau2, delay = params
    return from_measured_start(data, lambda grid, signal, delayed: simulate_axis(
        grid, signal, tau1, tau2, delay if delayed else 0.0))


def axis_nrmse(data, params, model=None) -> float:
    """
    Return RMS(measured - model) / RMS(measured - its mean) on the data's fitted part.

    ``model``: None for the two lags (tau1, tau2, delay), ``OnlineModel`` for its own.
    """
    fitted = data[3] > 0.0
    response = axis_response if model is None else model.response
    error = (response(data, params) - data[2])[fitted]
    return float(np.sqrt(np.mean(error ** 2)) / max(float(np.std(data[2][fitted])), 1e-12))


GUESSES = ((0.03, 0.005, 0.005), (0.1, 0.05, 0.01), (0.3, 0.1, 0.02))


FIT_LOWER = np.array([TAU_BOUNDS_S[0], 0.0, DELAY_BOUNDS_S[0]])
FIT_UPPER = np.array([TAU_BOUNDS_S[1], TAU_BOUNDS_S[1], DELAY_BOUNDS_S[1]])


def axis_residual(data, model=None):
    """Return the weighted residual function of one axis's parameters (``model`` as above)."""
    _, _, y, weights = data
    response = axis_response if model is None else model.response
    return lambda params: weights * (response(data, params) - y)


def fit_axis(t_sp, setpoint, t_rate, rate, weights_tau=None, dt=FIT_DT_S, guesses=GUESSES):
    """
    Fit one axis's loop to (setpoint, rate) samples; return an AxisFit or None.

    None: no usable data (``axis_data``) or no finite fit. The fit starts from each of
    ``guesses`` ((tau1, tau2, delay) s) and keeps the best.
    """
    data = axis_data(t_sp, setpoint, t_rate, rate, weights_tau, dt)
    if data is None:
        return None
    residual = axis_residual(data)
    best = None
    for guess in guesses:
        guess = np.clip(guess, FIT_LOWER, FIT_UPPER - 1e-9)
        try:
            result = least_squares(residual, guess, bounds=(FIT_LOWER, FIT_UPPER),
                                   x_scale=0.05)
        except (ValueError, FloatingPointError):
            continue
        if np.all(np.isfinite(result.x)) and (best is None or result.cost < best.cost):
            best = result
    if best is None:
        return None
    return axis_fit(data, best.x, best.cost, best.jac)


def axis_fit(data, params, cost, jacobian, model=None) -> AxisFit:
    """
    Return the AxisFit of a least-squares solution: its 63 % time, stds and quality.

    ``params`` as fitted (``model`` as for ``axis_nrmse``); ``std`` is theirs.
    """
    params = np.asarray(params, dtype=float)

    def time_to_63(p):
        return step_time(*p) if model is None else model.step_time(p)
    if model is None:
        tau1, tau2, delay = max(params[0], params[1]), min(params[0], params[1]), params[2]
    else:
        (tau1, tau2), delay = model.lags(params), params[model.NAMES.index('delay_s')]
    nrmse = axis_nrmse(data, params, model)
    dof = max(len(data[0]) - len(params), 1)
    sigma2 = 2.0 * cost / dof
    t63 = time_to_63(params)
    try:
        covariance = np.linalg.pinv(jacobian.T @ jacobian) * sigma2
        std = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
        # the 63 % time's std by the delta method: its gradient in the parameters
        gradient = np.array([(time_to_63(params + step) - t63) / 1e-5
                             for step in 1e-5 * np.eye(len(params))])
        t63_std = float(np.sqrt(max(gradient @ covariance @ gradient, 0.0)))
    except (np.linalg.LinAlgError, ValueError):
        std, t63_std = np.full(len(params), np.inf), math.inf
    online = () if model is None else tuple(float(v) for v in params)
    return AxisFit(float(tau1), float(tau2), float(delay), t63,
                   tuple(float(v) for v in std), t63_std, nrmse, int(len(data[0])), online)


class OnlineModel:
    """
    The online identification's model of one axis's rate loop, and what it takes.

        G(s) = (1 + p (1 + k) s) e^(-d s) / ((T^2 s^2 + 2 zeta T s + 1)(1 + p s))

    fitted as (T, zeta, d, k, p) (``NAMES``). A rate PID as PX4's closes a fast, damped pair
    (its P and D on the filtered gyro, the motor lag) and, through the integrator, a slow
    dipole: the rate runs past its setpoint by about k and comes back with p. Against the
    px4_like loops' open-loop steps it reproduces each 63 % time to 0.5 %, where two lags
    with a zero came 2-8 % off and fitted in closed loop up to 19 % (docs/history.md). As
    state space (the dipole first, then the pair): z' = (u - z) / p, w = (1 + k) u - k z,
    x1' = x2, x2' = (w - x1 - 2 zeta T x2) / T^2, the rate x1.
    """

    NAMES = ('pair_s', 'damping', 'delay_s', 'dipole_gain', 'dipole_s')
    LOWER = np.array([0.001, 0.1, DELAY_BOUNDS_S[0], 0.0, 0.01])
    UPPER = np.array([0.5, 3.0, DELAY_BOUNDS_S[1], 1.0, 5.0])
    # starts of a fit: a fast, a middle and a slow loop, each with a small dipole
    GUESSES = ((0.025, 0.7, 0.01, 0.1, 0.5), (0.05, 0.6, 0.02, 0.1, 1.0),
               (0.12, 0.9, 0.05, 0.1, 0.3))
    STEP_POINTS = 4000              # the step response's grid, over the pair's settling

    @staticmethod
    def transfer(params, dt):
        """Return (b, a) of the model over dt, the dead time apart (exact zero-order hold)."""
        from flmpc_ros.core.prediction import zoh
        pair, damping, _, gain, dipole = params
        a = np.array([[-1.0 / dipole, 0.0, 0.0], [0.0, 0.0, 1.0],
                      [-gain / pair ** 2, -1.0 / pair ** 2, -2.0 * damping / pair]])
        b = np.array([[1.0 / dipole], [0.0], [(1.0 + gain) / pair ** 2]])
        ad, bd = zoh(a, b, dt)
        # the discrete poles are the continuous ones mapped, e^(lambda dt); with
        # den = z^3 + a1 z^2 + a2 z + a3, C adj(zI - Ad) Bd has the coefficients
        # C Bd, C (Ad + a1) Bd and C (Ad^2 + a1 Ad + a2) Bd (Faddeev-LeVerrier)
        roots = (-damping + np.sqrt(complex(damping ** 2 - 1.0)) * np.array([1.0, -1.0])) / pair
        den = np.real(np.poly(np.exp(np.append(roots, -1.0 / dipole) * dt)))
        first = bd[:, 0]
        second = ad @ first + den[1] * first
        third = ad @ second + den[2] * first
        return np.array([0.0, first[1], second[1], third[1]]), den

    @staticmethod
    def simulate(t, setpoint, params, delayed=True, transfer=None):
        """
        Return the model's rate at t (uniform grid) from rest, the setpoint held.

        ``transfer``: the model's (b, a) over the grid's step, if already at hand.
        """
        from scipy.signal import lfilter
        delay = params[2]
        if delayed and delay > 0.0:
            setpoint = np.interp(t - delay, t, setpoint, left=setpoint[0])
        b, a = transfer or OnlineModel.transfer(params, t[1] - t[0])
        return lfilter(b, a, setpoint)

    @staticmethod
    def response(data, params):
        """Return the model's rate on the data's grid (``from_measured_start``)."""
        grid = data[0]
        transfer = OnlineModel.transfer(params, grid[1] - grid[0])
        return from_measured_start(data, lambda grid, signal, delayed: OnlineModel.simulate(
            grid, signal, params, delayed, transfer))

    @staticmethod
    def _step(params):
        """Return (t, unit step response) without the dead time, over the pair's settling."""
        pair, damping, _, _, dipole = params
        span = 10.0 * pair * (1.0 + 2.0 * damping)
        if dipole < 5.0 * pair * (1.0 + 2.0 * damping):
            span += 10.0 * dipole      # a dipole as fast as the pair: its tail on the grid
        t = np.linspace(0.0, span, OnlineModel.STEP_POINTS + 1)
        return t, OnlineModel.simulate(t, np.ones_like(t), params, delayed=False)

    @staticmethod
    def step_time(params, level=STEP_LEVEL) -> float:
        """Return the time the step response first reaches ``level`` (dead time included)."""
        return float(params[2] + time_to_level(*OnlineModel._step(params), level))

    @staticmethod
    def peak_gain(params) -> float:
        """
        Return the step response's total variation (the impulse response's L1 norm).

        Past the grid the pair has settled and the rate follows the dipole's decay to the
        setpoint, monotone: what is left of the variation is the distance to 1.
        """
        _, response = OnlineModel._step(params)
        travelled = np.sum(np.abs(np.diff(np.concatenate(([0.0], response)))))
        return float(travelled + abs(response[-1] - 1.0))

    @staticmethod
    def lags(params) -> tuple:
        """Return the pair as two lags, tau1 >= tau2: real roots, or T twice if underdamped."""
        pair, damping = params[0], params[1]
        if damping <= 1.0:
            return float(pair), float(pair)
        spread = math.sqrt(damping ** 2 - 1.0)
        return float(pair * (damping + spread)), float(pair * (damping - spread))

    @staticmethod
    def from_prior(prior: RateLoopModel, axis: int) -> tuple:
        """
        Return the prior's axis as a start of the fit.

        Two lags: the pair with the same roots; one lag tau: a critically damped pair of
        tau / 2 (its 63 % time 1.07 tau); a small dipole either way.
        """
        tau1, tau2, delay = prior.tau1_s[axis], prior.tau2_s[axis], prior.delay_s[axis]
        if min(tau1, tau2) > 0.0:
            pair = math.sqrt(tau1 * tau2)
            damping = (tau1 + tau2) / (2.0 * pair)
        else:
            pair, damping = max(tau1, tau2, 2.0 * OnlineModel.LOWER[0]) / 2.0, 1.0
        guess = (pair, damping, delay, 0.1, 0.5)
        guess = np.clip(guess, OnlineModel.LOWER, OnlineModel.UPPER - 1e-9)
        return tuple(float(v) for v in guess)


def without_coupling(data, t_rate, rates, inertia, axis):
    """
    Return one axis's data with the rigid body's gyroscopic coupling taken out.

    The loop rejects the coupling's angular acceleration sigma (flmpc_ros.core.model, from
    the measured rates of all three axes and the inertia) as any disturbance of the rate:
    for a loop T(s) whose controller acts on the rate error, omega = T u + (1 - T) x with
    x the integral of sigma, so omega - x = T (u - x), and the fit of (u - x, omega - x)
    is T's alone. PX4's D term acts on the measured rate only, which makes this an
    approximation; behind the px4_like loops it takes the fast yaw's coupling out of the
    roll and pitch fits (docs/history.md).
    """
    from flmpc_ros.core.model import gyroscopic_coupling
    grid, u, y, weights = data
    rates_on_grid = np.column_stack([np.interp(grid, t_rate, rates[:, i]) for i in range(3)])
    sigma = gyroscopic_coupling(rates_on_grid, np.asarray(inertia, dtype=float))[:, axis]
    x = np.concatenate(([0.0], np.cumsum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(grid))))
    return grid, u - x, y - x, weights


TRIALS_PER_STEP = 2                # StepwiseFit: trial moves per step at most


class StepwiseFit:
    """
    Bounded least squares one Levenberg-Marquardt iteration at a time (``step``).

    What ``fit_axis`` does with scipy, cut into pieces of bounded cost: scipy's solver
    runs to the end in one call, about 80 model evaluations, 7-30 ms for an 8 s window,
    too long for a control step of 10 ms; a call capped at a few evaluations restarts its
    trust region each time and does not converge. Here each ``step`` costs one forward-
    difference Jacobian (three evaluations, reused after a rejected step) and at most
    ``TRIALS_PER_STEP`` trials, the damping raised after each rejected one.
    The bounds are kept by projection (a box: each parameter clipped). ``done`` once the
    cost stops falling (relative ``ftol``), the step vanishes or ``max_iterations`` pass;
    then ``params``, ``cost`` and ``jacobian`` (at ``params``) are the solution's.
    """

    def __init__(self, residual, guess, lower=FIT_LOWER, upper=FIT_UPPER, max_iterations=60,
                 ftol=1e-8, xtol=1e-8):
        self.residual, self.lower, self.upper = residual, lower, upper
        self.max_iterations, self.ftol, self.xtol = max_iterations, ftol, xtol
        self.params = np.clip(np.asarray(guess, dtype=float), lower, upper - 1e-9)
        self._r = residual(self.params)
        self.cost = 0.5 * float(self._r @ self._r)
        self.jacobian = None
        self.damping, self._growth, self.iterations = 1.0, 2.0, 0
        self.done = not math.isfinite(self.cost)

    def _jacobian(self):
        jacobian = np.empty((len(self._r), len(self.params)))
        for i in range(len(self.params)):
            h = 1.5e-8 * max(1.0, abs(self.params[i]))
            if self.params[i] + h > self.upper[i]:
                h = -h                    # at the upper bound: the backward difference
            shifted = self.params.copy()
            shifted[i] += h
            jacobian[:, i] = (self.residual(shifted) - self._r) / h
        return jacobian

    def step(self) -> bool:
        """Run one iteration (at most ``TRIALS_PER_STEP`` trials); return ``done``."""
        if self.done:
            return True
        if self.jacobian is None:
            self.jacobian = self._jacobian()
        normal = self.jacobian.T @ self.jacobian
        gradient = self.jacobian.T @ self._r
        scale = np.diag(np.maximum(np.diag(normal), 1e-12))
        self.iterations += 1
        for _ in range(TRIALS_PER_STEP):
            try:
                move = -np.linalg.solve(normal + self.damping * scale, gradient)
            except np.linalg.LinAlgError:
                self.done = True
                break
            trial = np.clip(self.params + move, self.lower, self.upper)
            move = trial - self.params
            r_trial = self.residual(trial)
            cost = 0.5 * float(r_trial @ r_trial)
            # the fall the linear model promised for the (projected) move
            predicted = -(gradient @ move) - 0.5 * move @ normal @ move
            if math.isfinite(cost) and cost < self.cost and predicted > 0.0:
                # Nielsen's damping update: by how well the fall matched the promise
                quality = (self.cost - cost) / predicted
                falling = self.cost - cost
                self.params, self._r, self.cost = trial, r_trial, cost
                self.jacobian = None
                self.damping *= max(1.0 / 3.0, 1.0 - (2.0 * quality - 1.0) ** 3)
                self._growth = 2.0
                small = float(np.max(np.abs(move))) <= self.xtol * (
                    self.xtol + float(np.max(np.abs(self.params))))
                self.done = falling <= self.ftol * self.cost or small
                break
            self.damping *= self._growth
            self._growth *= 2.0
            if self.damping > 1e12:
                self.done = True
                break
        if self.iterations >= self.max_iterations:
            self.done = True
        if self.done and self.jacobian is None:
            self.jacobian = self._jacobian()
        return self.done


def fit_rate_loop(t_sp, setpoint, t_rate, rate, weights_tau=None) -> list:
    """Fit the three axes; return a list of AxisFit (or None per axis)."""
    setpoint, rate = np.asarray(setpoint, dtype=float), np.asarray(rate, dtype=float)
    return [fit_axis(t_sp, setpoint[:, i], t_rate, rate[:, i], weights_tau) for i in range(3)]


PEAK_GAIN_DT_S = 0.01               # the impulse response's grid
PEAK_GAIN_LENGTH_S = 2.0            # its length: past the slowest loop's settling
PEAK_GAIN_LENGTHS_PER_T63 = 20.0    # from a fit: this many 63 % times (a ringing loop's
PEAK_GAIN_MIN_LENGTH_S = 0.5        # response is long; taps past it add only noise to G)
PEAK_GAIN_SMOOTHING = 1.0           # second-difference penalty, relative to the data's scale


def axis_peak_gain(t_sp, setpoint, t_rate, rate, dt=PEAK_GAIN_DT_S,
                   length_s=PEAK_GAIN_LENGTH_S, smoothing=PEAK_GAIN_SMOOTHING):
    """
    Return one axis loop's peak gain from (setpoint, rate) samples, or None if unusable.

    The peak gain G is the most the rate can reach per unit of a bounded setpoint,
    whatever the setpoint's shape: the L1 norm of the loop's impulse response. The two
    lags have G = 1; a loop that overshoots (PX4's rate PID) has more, and flmpc_rate keeps
    the rates within their bounds only with them backed off to omega_max / G
    (``rate_margin``, docs/autopilot_controller.md). The impulse response is fitted to the
    log as a finite one on the increments (dy_k = sum_j h_j du_(k-j): an offset or a
    drift of the rate does not enter), by least squares with a second-difference penalty
    (the response is smooth on the grid's scale, the rate's noise is not). Noise can only
    add to the sum of |h_j|: G comes out high, on the safe side.
    """
    data = axis_data(t_sp, setpoint, t_rate, rate, dt=dt)
    if data is None:
        return None
    _, u, y, _ = data
    taps = int(round(length_s / dt))
    du, dy = np.diff(u), np.diff(y)
    if len(du) < 3 * taps:
        return None
    # row k: du_k, du_(k-1), ..., du_(k-taps+1) against dy_k
    regressors = np.lib.stride_tricks.sliding_window_view(du, taps)[:, ::-1]
    normal = regressors.T @ regressors
    scale = float(np.trace(normal)) / taps
    if not scale > 0.0:
        return None
    second = np.diff(np.eye(taps), n=2, axis=0)
    try:
        response = np.linalg.solve(normal + smoothing * scale * (second.T @ second),
                                   regressors.T @ dy[taps - 1:])
    except np.linalg.LinAlgError:
        return None
    gain = float(np.sum(np.abs(response)))
    return gain if math.isfinite(gain) else None


def peak_gains(t_sp, setpoint, t_rate, rate, fits) -> list:
    """
    Return each axis's peak gain (``axis_peak_gain``), None where the axis has no fit.

    The impulse response is taken over PEAK_GAIN_LENGTHS_PER_T63 of the fit's 63 % times
    (within [PEAK_GAIN_MIN_LENGTH_S, PEAK_GAIN_LENGTH_S]): long enough for a loop that
    rings, and no longer, since every tap past the response adds noise to G.
    """
    setpoint, rate = np.asarray(setpoint, dtype=float), np.asarray(rate, dtype=float)
    gains = []
    for axis, fit in enumerate(fits):
        if fit is None:
            gains.append(None)
            continue
        length = min(max(PEAK_GAIN_LENGTHS_PER_T63 * fit.time_to_63_s, PEAK_GAIN_MIN_LENGTH_S),
                     PEAK_GAIN_LENGTH_S)
        gains.append(axis_peak_gain(t_sp, setpoint[:, axis], t_rate, rate[:, axis],
                                    length_s=length))
    return gains


def margin_for_peak_gain(gain, rate_min, rate_max) -> np.ndarray:
    """Return the back-off (rad/s per axis) that keeps the rates within bounds: w (1 - 1/G)."""
    room = np.minimum(-np.asarray(rate_min, dtype=float), np.asarray(rate_max, dtype=float))
    return room * (1.0 - 1.0 / np.maximum(np.asarray(gain, dtype=float), 1.0))


@dataclass
class _FitJob:
    """A fit of one axis under way: its data, the starts left, the best solution so far."""

    axis: int
    data: tuple
    guesses: list
    explained: bool               # the fit in use explained the window when it began
    current: AxisFit = None       # that fit (None: the axis was not confident)
    solver: StepwiseFit = None
    best: StepwiseFit = None


class RateLoopIdentifier:
    """
    Online identification of the rate loop from (setpoint, rate) pairs, per axis.

    ``add_setpoint(t, rates)`` / ``add_rate(t, rates)`` take samples (non-finite ones are
    dropped and counted); ``update(t)``, called once per control step, starts a fit of
    one axis every ``period_s`` on the last ``window_s`` (forgetting: weights decaying
    with ``forgetting_s``) when the setpoint moved by at least ``excitation`` rad/s on
    that axis, and runs the fit under way one iteration further on every other call; an
    axis is confident once its fit's normalized error is below ``max_nrmse`` and its 63 %
    time's relative std below ``max_uncertainty``; ``model`` then carries it (its
    ``planned`` lags) and ``peak_gains`` its overshoot. ``inertia`` (kg m^2, the diagonal):
    the gyroscopic coupling is taken out of each axis's pairs (``without_coupling``);
    None fits them as they are.

    A confident axis keeps the most informative fit: a refit replaces it when its 63 %
    time's relative std is no larger, or whatever it is when the fit in use no longer
    explains the window (the loop changed). The window is long enough to hold a step's
    whole response behind a slow yaw loop: the first fit that passes the gate comes from
    the step's first 2 s, and the later ones, with more of it, are the better ones.
    """

    def __init__(self, prior: RateLoopModel, window_s=8.0, period_s=0.2, forgetting_s=8.0,
                 excitation=0.2, max_nrmse=0.25, max_uncertainty=0.15, min_span_s=2.0,
                 inertia=None):
        self.prior = prior
        self.inertia = None if inertia is None else np.asarray(inertia, dtype=float)
        self.min_span_s = min_span_s
        self.window_s, self.period_s, self.forgetting_s = window_s, period_s, forgetting_s
        self.excitation, self.max_nrmse, self.max_uncertainty = \
            excitation, max_nrmse, max_uncertainty
        # the fits' filter now, at start-up: imported in a control step it stalls that step
        # for about 0.6 s (simulate_axis imports it lazily for the nodes that never fit)
        import scipy.signal  # noqa: F401
        self.reset()

    def reset(self):
        self.setpoints, self.rates = [], []
        self.fits = [None, None, None]
        self.confident = [False, False, False]
        self.rejected_samples = 0
        self.fits_run = 0
        self._next_fit = None
        self._job = None
        self._axis = 2

    def _add(self, store, t, values):
        values = np.asarray(values, dtype=float).reshape(-1)
        if values.shape != (3,) or not (math.isfinite(t) and np.all(np.isfinite(values))):
            self.rejected_samples += 1
            return
        if store and t <= store[-1][0]:
            return
        store.append((float(t), values))
        horizon = t - self.window_s - 1.0
        while store and store[0][0] < horizon:
            store.pop(0)

    def add_setpoint(self, t, rates):
        self._add(self.setpoints, t, rates)

    def add_rate(self, t, rates):
        self._add(self.rates, t, rates)

    def update(self, t) -> bool:
        """Run one step of the fit under way, or start one if due; say if the model changed."""
        if self._job is not None:
            return self._advance()
        if self._next_fit is None:
            self._next_fit = t + self.period_s
        if t < self._next_fit or len(self.setpoints) < 2 or len(self.rates) < 20:
            return False
        if t - max(self.setpoints[0][0], self.rates[0][0]) < self.min_span_s:
            return False    # a short window: the slow part of the response unseen
        self._next_fit = t + self.period_s
        t_sp = np.array([s[0] for s in self.setpoints])
        sp = np.array([s[1] for s in self.setpoints])
        t_r = np.array([s[0] for s in self.rates])
        r = np.array([s[1] for s in self.rates])
        keep_sp, keep_r = t_sp >= t - self.window_s, t_r >= t - self.window_s
        if keep_sp.sum() < 2:
            return False
        for _ in range(3):    # one axis per fit (round robin)
            axis = self._axis = (self._axis + 1) % 3
            if np.ptp(sp[keep_sp, axis]) >= self.excitation:   # the excitation gate
                break
        else:
            return False
        data = axis_data(t_sp[keep_sp], sp[keep_sp, axis], t_r[keep_r], r[keep_r, axis],
                         self.forgetting_s, ONLINE_FIT_DT_S)
        if data is None:
            return False
        if self.inertia is not None:
            data = without_coupling(data, t_r[keep_r], r[keep_r], self.inertia, axis)
        current = self.fits[axis] if self.confident[axis] else None
        if current is not None:
            guesses = [current.params]
            explained = axis_nrmse(data, current.params, OnlineModel) <= self.max_nrmse
        else:
            guesses = list(OnlineModel.GUESSES) + [OnlineModel.from_prior(self.prior, axis)]
            explained = False
        self._job = _FitJob(axis, data, guesses, explained, current)
        return False

    def _advance(self) -> bool:
        """
        Run one piece of the fit under way; apply it at the end, say if the model changed.

        One piece per control step, each of bounded cost: a start's first residual, one
        of its iterations, or the best solution's evaluation and use once every start ran
        (the data set up, in ``update``, is a piece too).
        """
        job = self._job
        if job.solver is None and not job.guesses:
            return self._apply(job)
        if job.solver is None:
            job.solver = StepwiseFit(axis_residual(job.data, OnlineModel), job.guesses.pop(0),
                                     OnlineModel.LOWER, OnlineModel.UPPER,
                                     ONLINE_MAX_ITERATIONS, ftol=ONLINE_FTOL)
            return False
        if job.solver.step():
            solver, job.solver = job.solver, None
            if np.all(np.isfinite(solver.params)) and math.isfinite(solver.cost) and \
                    (job.best is None or solver.cost < job.best.cost):
                job.best = solver
        return False

    def _apply(self, job: _FitJob) -> bool:
        """Use a finished fit's best solution if it is confident (and better than the last)."""
        self._job = None
        self.fits_run += 1
        if job.best is None:
            return False
        fit = axis_fit(job.data, job.best.params, job.best.cost, job.best.jacobian,
                       OnlineModel)
        good = fit.nrmse <= self.max_nrmse and \
            fit.relative_uncertainty() <= self.max_uncertainty
        if not good or (job.explained and
                        fit.relative_uncertainty() > job.current.relative_uncertainty()):
            return False
        self.fits[job.axis] = fit
        self.confident[job.axis] = True
        return True

    @property
    def model(self) -> RateLoopModel:
        """Return the prior with every confident axis replaced by its fit."""
        tau1, tau2, delay = (list(v) for v in (self.prior.tau1_s, self.prior.tau2_s,
                                               self.prior.delay_s))
        for axis, fit in enumerate(self.fits):
            if fit is not None and self.confident[axis]:
                tau1[axis], tau2[axis], delay[axis] = fit.planned()
        return RateLoopModel(tuple(tau1), tuple(tau2), tuple(delay))

    def peak_gains(self) -> np.ndarray:
        """Per axis: the confident fit's peak gain (1 where unfitted: the prior's lags)."""
        return np.array([fit.peak_gain() if fit is not None and self.confident[i] else 1.0
                         for i, fit in enumerate(self.fits)])

    def uncertainty(self, prior_uncertainty: float) -> np.ndarray:
        """Per axis: the relative uncertainty of the 63 % time (the prior's where unfitted)."""
        return np.array([max(fit.relative_uncertainty(), MODEL_UNCERTAINTY_FLOOR)
                         if fit is not None and self.confident[i] else prior_uncertainty
                         for i, fit in enumerate(self.fits)])

    def report(self) -> dict:
        return {'rate_loop_confident': list(self.confident),
                'rate_loop_time_to_63_s': self.model.time_to_63().tolist(),
                'rate_loop_fits': [None if f is None else f.as_dict() for f in self.fits],
                'rate_loop_peak_gains': self.peak_gains().tolist(),
                'rate_loop_rejected_samples': self.rejected_samples,
                'rate_loop_fits_run': self.fits_run}
