"""
FLMPC for the plant an autopilot presents to SET_ATTITUDE_TARGET (issue 14).

Through MAVLink the output is a body-rate target, and the autopilot's rate loop turns it
into torque. The prediction model is that plant (docs/autopilot_controller.md):

    Phi_dot   = W(Phi) omega                                 attitude kinematics (eq. 4)
    omega_dot = (omega_cmd(t - d) - omega) / tau             the rate loop, per axis
                                                             (tau = 0: omega = omega_cmd)

Feedback linearization through W: with z = (phi, phi_dot, theta, theta_dot, psi, psi_dot)
and the virtual input w = Phi_dot + tau Phi_ddot (an Euler-rate command; v = Phi_ddot =
(w - Phi_dot) / tau), the law

    omega_cmd = W^-1 (w - tau W_dot omega)

makes every axis the linear lag  z_i'' = (w_i - z_i') / tau, exactly. Written in w rather
than v the law stays sound at tau = 0 (the ideal loop: omega_cmd = W^-1 w, z_i' = w_i),
and the per-period discretization (exact ZOH, a = exp(-Ts / tau)) is continuous there.

The incremental MPC of FLMPC then plans the increments of w (``IncrementalMPC``'s QP
layout, backends and soft-bound fallback), with W, W^-1 and W_dot omega evaluated at the
states predicted by the previous plan shifted by a step. Constraints, all linear in dV:

- body rates at k+i, i = 1..Np:  omega_min <= W^-1(Phi_i) Phi_dot_i <= omega_max, the
  exact polytope of admissible Euler rates (``rate_polytope``);
- the command at k+j:            omega_min <= omega_cmd_j <= omega_max;
- the autopilot's torque authority over each period (``rate_change_bounds``):
  U_min / I <= (1 - a) / Ts (omega_cmd_j - omega_j) - sigma(omega_j) <= U_max / I,
  i.e. |omega_cmd - omega| <= tau U_max / I for tau >> Ts, and Ts U_max / I at tau = 0.

Delay compensation: the state is predicted from its stamp to the instant the command
takes effect (``set_timing``: its age plus the link's one-way delay d) through the lag
model and the rate commands sent since (a short history with send times), so the plan
starts where the autopilot will be when it receives this command.
"""

from collections import deque
import math
import time

from flmpc_ros.core.controllers.base import StepInfo
from flmpc_ros.core.controllers.mpc import IncrementalMPC, W_INV_PATTERN
from flmpc_ros.core.controllers.qp import INFINITY, QPResult
from flmpc_ros.core.estimator import rate_bounds_with_margin
from flmpc_ros.core.model import (
    affine_model_kernel, dynamics_coefficients, euler_rate_matrix, euler_rate_matrix_inverse,
    euler_rates_from_trig, gyroscopic_coupling, matvec)
from flmpc_ros.core.prediction import incremental_prediction
from flmpc_ros.core.rate_loop import (
    extended_model, lag_input, margin_for_peak_gain, RateLoopIdentifier, RateLoopModel)
import numpy as np

# RK4 substeps of at most 5 ms on Phi_dot = W omega, omega exact: the prediction's error
# is far below a rate sensor's (the tests check it against solve_ivp to 1e-6 rad)
COMPENSATION_MAX_SUBSTEP_S = 5e-3
HISTORY_LENGTH = 256  # rate commands kept: 2.5 s at 100 Hz, far more than any link delay
LAG_MEMORY = 8.0      # after 8 lag times a command's step has settled to 3e-4 of itself
MAX_QP_DATA = 1e20


def lag_discretization(tau_s: float, ts: float):
    """
    Return (a, beta, gamma) of one axis of the lag over Ts with the command held.

    phi_dot[k+1] = a phi_dot[k] + (1 - a) w,  phi[k+1] = phi[k] + beta phi_dot[k] + gamma w,
    a = exp(-Ts / tau), beta = tau (1 - a), gamma = Ts - beta; at tau = 0: a = beta = 0.
    """
    if not (math.isfinite(tau_s) and tau_s >= 0.0):
        raise ValueError(f'tau must be a finite number >= 0 s, got {tau_s!r}')
    a = math.exp(-ts / tau_s) if tau_s > 0.0 else 0.0
    beta = tau_s * (1.0 - a)
    return a, beta, ts - beta


def lag_model(tau_s: float, ts: float):
    """Return Ad, Bd of z = (phi, phi_dot, theta, theta_dot, psi, psi_dot) under the lag."""
    a, beta, gamma = lag_discretization(tau_s, ts)
    ad, bd = np.zeros((6, 6)), np.zeros((6, 3))
    for axis in range(3):
        angle, rate = 2 * axis, 2 * axis + 1
        ad[angle, angle], ad[angle, rate], ad[rate, rate] = 1.0, beta, a
        bd[angle, axis], bd[rate, axis] = gamma, 1.0 - a
    return ad, bd


def lag_kinematics_step(x, rate_cmd, tau_s, h: float) -> list:
    """
    Advance x = (phi, theta, psi, p, q, r) by h under the lag with ``rate_cmd`` held.

    omega(s) = cmd + (omega_0 - cmd) exp(-s / tau) exactly (omega = cmd at tau = 0);
    Phi by one RK4 step of Phi_dot = W(Phi) omega(s). ``tau_s``: one for all axes or
    one per axis. Plain floats: a 6-vector.
    """
    x = [float(value) for value in x]
    cmd = [float(value) for value in rate_cmd]
    taus = [float(tau_s)] * 3 if np.ndim(tau_s) == 0 else [float(t) for t in tau_s]
    gap = [x[3 + i] - cmd[i] for i in range(3)]
    decay_half = [math.exp(-0.5 * h / tau) if tau > 0.0 else 0.0 for tau in taus]
    decay_end = [d * d for d in decay_half]
    rates = ([x[3 + i] if taus[i] > 0.0 else cmd[i] for i in range(3)],
             [cmd[i] + gap[i] * decay_half[i] for i in range(3)],
             [cmd[i] + gap[i] * decay_end[i] for i in range(3)])

    def kinematics(attitude, omega):
        phi, theta = attitude[0], attitude[1]
        return euler_rates_from_trig(math.sin(phi), math.cos(phi), math.sin(theta),
                                     math.cos(theta), *omega)

    half, sixth, attitude = 0.5 * h, h / 6.0, x[0:3]
    k1 = kinematics(attitude, rates[0])
    k2 = kinematics([a + half * b for a, b in zip(attitude, k1)], rates[1])
    k3 = kinematics([a + half * b for a, b in zip(attitude, k2)], rates[1])
    k4 = kinematics([a + h * b for a, b in zip(attitude, k3)], rates[2])
    attitude = [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                for a, b1, b2, b3, b4 in zip(attitude, k1, k2, k3, k4)]
    return attitude + rates[2]


def predict_through_lag(x, schedule, horizon_s: float, tau_s,
                        max_substep: float = COMPENSATION_MAX_SUBSTEP_S) -> np.ndarray:
    """
    Return the state ``horizon_s`` after x, each rate command of ``schedule`` held in turn.

    ``schedule``: (offset_s, rate_cmd) pairs in time order, offsets from the time of x;
    each command acts from its offset to the next one's; before the first offset the
    rate loop holds the measured rates (the command in effect is unknown).
    """
    state = [float(value) for value in x]
    elapsed, command = 0.0, state[3:6]
    pieces = [(float(offset), cmd) for offset, cmd in schedule] + [(horizon_s, None)]
    for offset, next_command in pieces:
        until = min(max(offset, 0.0), horizon_s)
        span = until - elapsed
        if span > 0.0:
            count = max(1, int(math.ceil(span / max_substep - 1e-9)))
            for _ in range(count):
                state = lag_kinematics_step(state, command, tau_s, span / count)
            elapsed = until
        if next_command is not None:
            command = [float(value) for value in next_command]
    return np.array(state)


def euler_rate_derivative(x, coefficients, jacobian=None) -> np.ndarray:
    """
    Return W_dot omega = d(W)/dt omega at states x (n, 6), with Phi_dot = W omega.

    W_dot omega = d(W omega)/d phi phi_dot + d(W omega)/d theta theta_dot: the first two
    columns of eq. 5's Jacobian (``affine_model_kernel``), rows 0-2. ``coefficients``:
    ``dynamics_coefficients(inertia)`` (the kernel's argument; these rows do not use it).
    """
    x = np.asarray(x, dtype=float).reshape(-1, 6)
    jacobian = np.zeros((6, 10)) if jacobian is None else jacobian
    out = np.empty((x.shape[0], 3))
    for i, state in enumerate(x):
        affine_model_kernel(state, np.zeros(3), coefficients, jacobian)
        euler_rates = jacobian[0:3, 3:6] @ state[3:6]  # W omega: columns 3-5 are W
        out[i] = jacobian[0:3, 0:2] @ euler_rates[0:2]
    return out


def rate_polytope(phi, theta, rate_min, rate_max):
    """
    Return (A, lower, upper): the Euler rates with omega_min <= omega <= omega_max.

    omega = W^-1 Phi_dot, so the admissible Phi_dot are exactly lower <= A Phi_dot <= upper,
    A = W^-1(phi, theta): a parallelepiped, the body-rate box mapped through W.
    """
    return euler_rate_matrix_inverse(phi, theta), np.asarray(rate_min), np.asarray(rate_max)


def rate_change_bounds(tau_s: float, ts: float, torque_min, torque_max, inertia, rates):
    """
    Return the bounds on omega_cmd - omega over one period that the torque allows.

    Over Ts the lag changes omega by (1 - a)(omega_cmd - omega); the torque that takes is
    I ((1 - a) / Ts (omega_cmd - omega) - sigma(omega)) (eq. 2), within [U_min, U_max].
    """
    taus = np.broadcast_to(np.asarray(tau_s, dtype=float), (3,))
    a = np.array([lag_discretization(float(tau), ts)[0] for tau in taus])
    reach = ts / (1.0 - a)  # tau for tau >> Ts, Ts for the ideal loop
    sigma = gyroscopic_coupling(np.asarray(rates, dtype=float), inertia)
    inertia = np.asarray(inertia, dtype=float)
    return reach * (torque_min / inertia + sigma), reach * (torque_max / inertia + sigma)


class RateFLMPC(IncrementalMPC):
    """FLMPC on the autopilot's plant: body-rate targets, an attitude target ahead, a torque."""

    name = 'flmpc_rate'
    weight_prefix = 'flmpc_rate'
    rate_rows = np.array([1, 3, 5])  # Euler-angle rates in z

    def __init__(self, settings, quad):
        # its own horizons: a slow rate loop needs a prediction long enough to see it
        horizon = settings['flmpc_rate.prediction_horizon'] or settings['prediction_horizon']
        moves = settings['flmpc_rate.control_horizon'] or settings['control_horizon']
        settings = settings.replace(prediction_horizon=horizon,
                                    control_horizon=min(moves, horizon))
        self.prior_model = RateLoopModel(settings['rate_loop_tau_s'],
                                         settings['rate_loop_tau2_s'],
                                         settings['rate_loop_delay_s'])
        self.prior_uncertainty = settings['rate_loop_uncertainty']
        self.reference_factor = settings['flmpc_rate.reference_factor']
        self.reference_min = settings['flmpc_rate.reference_min_s']
        self.short_lags = settings['flmpc_rate.short_lags']
        self.default_link_delay = settings['link_delay_s']
        self.lookahead = settings['target_lookahead_s']
        self.theta_guard = math.radians(settings['theta_guard_deg'])
        self.identifier = RateLoopIdentifier(self.prior_model, inertia=quad.inertia) \
            if settings['rate_loop_identify'] else None
        self.model = None
        self.tau = np.array(self.prior_model.tau1_s)
        super().__init__(settings, quad)
        self._inertia = quad.inertia
        self._coefficients = np.array(dynamics_coefficients(quad.inertia))
        self._jacobian = np.zeros((6, 10))  # affine_model_kernel's output, reused
        # the rate bounds the plan keeps: backed off by rate_margin (for a rate loop that
        # overshoots its setpoint), the same rows for the predicted rates and the commands
        self._set_rate_margin(self.manual_margin)
        self.z_desired = np.empty(self.np_ * 6)
        self._set_rate_model(self.prior_model, np.full(3, self.prior_uncertainty))
        self.tril = np.tril(np.ones((self.nc, self.nc)))
        # placeholders: every entry of the rate-change rows may be non-zero
        self.a_dense[self.rows_change, :self.n_dv] = 1.0
        input_mask = np.kron(self.tril, W_INV_PATTERN) != 0
        rate_mask = np.ones((3 * self.np_, self.n_dv), dtype=bool)
        self._setup_solver(input_mask, rate_mask, matrices_change=True)

    def _set_rate_margin(self, margin):
        """Back the rate bounds the plan keeps off by ``margin`` (rad/s per axis)."""
        self._rate_lo, self._rate_hi = rate_bounds_with_margin(self.rate_min, self.rate_max,
                                                               margin)
        relaxed = getattr(self, 'relaxed', None)
        if relaxed is not None:
            relaxed._set_rate_margin(margin)

    def _set_rate_model(self, model, uncertainty):
        """
        Predict with ``model`` (a RateLoopModel) from now on; ``uncertainty``: per axis.

        Builds the extended prediction (z, the lag states, the dead-time buffers) and
        keeps its z rows for the QP; the reference trajectory's time follows the model's
        63 % time, stretched by the uncertainty.
        """
        self.uncertainty = np.asarray(uncertainty, dtype=float)
        self.nominal_model = model
        # a dead time assumed longer than the loop's makes the prediction count commands
        # that already acted (a Smith predictor's weak side); shorter is the benign error:
        # the plan takes the short end of the uncertain dead time.
        shortened = 1.0 / (1.0 + self.uncertainty)
        delay = tuple(np.asarray(model.delay_s) * shortened)
        # A lag assumed longer than the loop's makes the law invert a slow loop that is not
        # there (rate commands past the rates wanted, which a fast loop flies: a ring), so
        # short_lags plans on their short end too, and the reference time, which then alone
        # keeps the outer loop slower than the rate loop, covers the long end: the 63 % time
        # of the model as given, stretched by (1 + uncertainty) below. The lags as given are
        # the faster choice when the model is known to within about 2x; their reference
        # time counts the dead time as planned (docs/autopilot_controller.md, robustness)
        self.time_to_63 = model.time_to_63() if self.short_lags else \
            RateLoopModel(model.tau1_s, model.tau2_s, delay).time_to_63()
        lag_scale = shortened if self.short_lags else np.ones(3)
        model = RateLoopModel(tuple(np.asarray(model.tau1_s) * lag_scale),
                              tuple(np.asarray(model.tau2_s) * lag_scale), delay)
        self.model = model
        self.tau = np.array(model.tau1_s)                      # the lag the FL law inverts
        self.tau_total = self.tau + np.array(model.tau2_s)     # the torque rows' lag
        self._a = np.exp(-self.ts / np.where(self.tau_total > 0, self.tau_total, np.inf))
        self._a[self.tau_total == 0.0] = 0.0
        stretched = self.reference_factor * self.time_to_63 * (1.0 + self.uncertainty)
        self.reference_time = np.maximum(self.reference_min, stretched) \
            if self.reference_factor > 0.0 else np.zeros(3)
        ad, bd, self.delay_steps = extended_model(model, self.ts)
        n = ad.shape[0]
        _, _, h_ext = incremental_prediction(ad, bd, self.np_, self.nc)
        rows = (np.arange(self.np_)[:, None] * n + np.arange(6)[None, :]).reshape(-1)
        h = h_ext[rows]
        self._set_prediction_model(np.zeros((self.np_ * 6, 6)), np.tile(np.eye(6), (self.np_, 1)),
                                   h)
        # the positional free response: z[k+i] = C Ad^i zeta[k] + C S_{i-1} Bd w[k-1]
        powers, power = [], np.eye(n)
        for _ in range(self.np_):
            power = power @ ad
            powers.append(power[:6])
        self.free_state = np.vstack(powers)
        self.free_input = h[:, :3].copy()
        self.n_extended = n
        times = self.ts * np.arange(1, self.np_ + 1)
        with np.errstate(divide='ignore', over='ignore'):
            self._reference_decay = np.where(
                self.reference_time > 0.0,
                np.exp(-times[:, None] / np.where(self.reference_time > 0.0,
                                                  self.reference_time, 1.0)), 0.0)
        if hasattr(self, 'qp'):
            self.qp.update(p_dense=self.hessian)
        relaxed = getattr(self, 'relaxed', None)
        if relaxed is not None:
            relaxed._set_rate_model(self.nominal_model, uncertainty)

    def _layout_rows(self):
        """Lay out IncrementalMPC's rows, then 3 Nc rows for the rate change (hard)."""
        super()._layout_rows()
        extra = 3 * self.nc
        self.rows_change = slice(self.n_rows, self.n_rows + extra)
        self.n_rows += extra
        self.a_dense = np.vstack((self.a_dense, np.zeros((extra, self.n_var))))
        self.lower = np.concatenate((self.lower, np.full(extra, -INFINITY)))
        self.upper = np.concatenate((self.upper, np.full(extra, INFINITY)))

    def _bind_kernel_terms(self):
        self._no_duals = np.zeros(self.n_rows)
        self.relaxed = self._relaxed_twin()

    @property
    def margin(self) -> np.ndarray:
        """Return the back-off of the rate bounds in use (``rate_margin``), rad/s per axis."""
        return self.rate_max - self._rate_hi

    # ----- timing -------------------------------------------------------------------------

    def reset(self):
        super().reset()
        self.prev_command = None          # omega_cmd sent last
        self.history = deque(maxlen=HISTORY_LENGTH)  # (sent_s, omega_cmd)
        self._state_age = 0.0
        self._link_delay = self.default_link_delay
        self._now = None
        self._now_given = None
        self._report = {'state_age_s': 0.0, 'link_delay_s': self.default_link_delay,
                        'compensation_s': 0.0, 'commands_in_window': 0,
                        'rate_loop_tau_s': self.tau.tolist(), 'clock_faults': 0}
        self.clock_faults = 0
        self._extended = None      # the lag states and dead-time buffers at the plan's start
        self._echoed = False       # whether the autopilot's own setpoint echo feeds the fit

    def set_timing(self, state_age_s: float, link_delay_s=None, now_s=None):
        """
        Say how old the next state is, and how long the command takes to act.

        state_age_s: now minus the state's stamp (s, >= 0; a negative age, a clock
        offset, counts as 0 and is counted in ``timing_report()['clock_faults']``); it
        applies to the next step only (a step without set_timing takes age 0).
        link_delay_s: one-way latency to the autopilot (s); None keeps the last one
        given (at first the parameter ``link_delay_s``). now_s: the time of the next
        step on any monotonic clock (s); None: the last one plus Ts. The command
        history is kept on this clock.
        """
        values = [state_age_s] + [v for v in (link_delay_s, now_s) if v is not None]
        try:
            finite = all(math.isfinite(float(value)) for value in values)
        except (TypeError, ValueError):
            finite = False
        if not finite:
            raise ValueError(f'set_timing needs finite numbers, got state_age_s={state_age_s!r}, '
                             f'link_delay_s={link_delay_s!r}, now_s={now_s!r}')
        if state_age_s < 0.0 or (link_delay_s is not None and link_delay_s < 0.0):
            self.clock_faults += 1
        self._state_age = max(0.0, float(state_age_s))
        if link_delay_s is not None:
            self._link_delay = max(0.0, float(link_delay_s))
        self._now_given = None if now_s is None else float(now_s)

    def timing_report(self) -> dict:
        """Return the latency and compensation horizon the last step used (s), for diagnostics."""
        return dict(self._report)

    def _advance_clock(self) -> float:
        if self._now_given is not None:
            now = self._now_given
        else:
            now = 0.0 if self._now is None else self._now + self.ts
        if self._now is not None and now < self._now:  # the clock went back: drop the history
            self.clock_faults += 1
            self.history.clear()
        self._now, self._now_given = now, None
        return now

    def _schedule(self, since_s, horizon_s):
        """Return the commands in effect from since_s on, as (offset_s, command) pairs."""
        delay, schedule = self._link_delay, []
        for sent, cmd in reversed(self.history):  # newest first: stop at the one in effect
            offset = sent + delay - since_s
            if offset < horizon_s:
                schedule.append((offset, cmd))
            if offset <= 0.0:
                break
        return schedule[::-1]

    def _compensate(self, x, now):
        """Return the state predicted from its stamp to when this step's command acts."""
        delay, age = self._link_delay, self._state_age
        horizon = age + delay
        stamp = now - age
        schedule = self._schedule(stamp, horizon)
        self._state_age = 0.0  # set_timing's age is for one step
        self._report = {'state_age_s': age, 'link_delay_s': delay, 'compensation_s': horizon,
                        'commands_in_window': len(schedule), 'rate_loop_tau_s': self.tau.tolist(),
                        'clock_faults': self.clock_faults}
        if self.model.first_order:
            self._extended = None
            if horizon <= 0.0:
                return x
            return predict_through_lag(x, schedule, horizon, self.tau)
        return self._compensate_extended(x, stamp, horizon)

    def _compensate_extended(self, x, stamp, horizon):
        """
        Predict x through dead time and both lags to when this command acts.

        The lag state x_i is a function of the commands alone (``lag_input``); the rates
        follow it through tau1 (``lag_kinematics_step``, x held over each substep at its
        midpoint value). Also sets the buffers of commands still in the dead time.
        """
        delay = self._link_delay
        # the commands that still shape the lag state: the last few lag times' worth
        keep = int(math.ceil((max(self.model.tau2_s) * LAG_MEMORY + max(self.model.delay_s)
                              + horizon) / self.ts)) + 2
        entries = list(self.history)[-keep:]
        sent = np.array([entry[0] for entry in entries])
        commands = np.array([entry[1] for entry in entries]).reshape(-1, 3)
        effect = [sent + delay + steps * self.ts for steps in self.delay_steps]
        tau2 = self.model.tau2_s
        base = np.array(x[3:6], dtype=float)
        state = [float(v) for v in x]
        count = max(1, int(math.ceil(horizon / COMPENSATION_MAX_SUBSTEP_S - 1e-9)))
        h = max(horizon, 0.0) / count
        times = stamp + h * np.append(np.arange(count) + 0.5, count)
        lags = lag_input(effect, commands, times, tau2, base)
        if horizon > 0.0:
            for i in range(count):
                state = lag_kinematics_step(state, lags[i], self.tau, h)
        lag_now = lags[-1]
        held = commands[-1] if len(commands) else base
        buffers = []
        for steps in self.delay_steps:       # newest first, padded with the oldest known
            recent = [commands[-1 - j] if j < len(commands) else
                      (commands[0] if len(commands) else held) for j in range(steps)]
            buffers.append(recent)
        self._extended = (lag_now, buffers)
        return np.array(state)

    # ----- the step -----------------------------------------------------------------------

    def observe_rate_setpoint(self, stamp_s: float, rates_frd) -> None:
        """
        Take the rate setpoint the autopilot says it flies (ATTITUDE_TARGET's body rates).

        ``stamp_s`` on the clock of ``set_timing``'s now_s. From the first one on, the
        identification fits these instead of this controller's own commands.
        """
        if self.identifier is not None:
            self._echoed = True
            self.identifier.add_setpoint(float(stamp_s), rates_frd)

    def estimator_report(self) -> dict:
        """Return the rate-loop model in use and the identification's state."""
        report = {'estimator': 'rate_loop', 'rate_margin': self.margin.tolist(),
                  'rate_loop_model': self.nominal_model.as_dict(),
                  'rate_loop_planned_model': self.model.as_dict(),
                  'rate_loop_time_to_63_s': self.time_to_63.tolist(),
                  'rate_loop_uncertainty': self.uncertainty.tolist(),
                  'reference_time_s': self.reference_time.tolist(),
                  'rate_loop_identify': self.identifier is not None}
        if self.identifier is not None:
            report.update(self.identifier.report())
            report['rate_loop_setpoint_source'] = 'echo' if self._echoed else 'commands'
        return report

    def reset_estimator(self):
        """Forget what was identified: predict with the configured rate loop again."""
        if self.identifier is not None:
            self.identifier.reset()
        self._set_rate_model(self.prior_model, np.full(3, self.prior_uncertainty))
        self._set_rate_margin(self.manual_margin)

    def _identify(self, measured, now):
        """Feed the identification (the measured rates, at their stamp) and use a new fit."""
        if self.identifier is None:
            return
        self.identifier.add_rate(now - self._state_age, measured[3:6])
        if self.identifier.update(now):
            self._set_rate_model(self.identifier.model,
                                 self.identifier.uncertainty(self.prior_uncertainty))
            # the fitted loop overshoots where the plan's lags do not: its rates kept within
            # the bounds by backing them off by its peak gain, as flmpc-identify does
            self._set_rate_margin(np.maximum(self.manual_margin, margin_for_peak_gain(
                self.identifier.peak_gains(), self.rate_min, self.rate_max)))

    def step(self, state, reference):
        start = time.perf_counter()
        measured, ref = self._prepare(state, reference)
        now = self._advance_clock()
        self._identify(measured, now)     # a new model first: the compensation follows it
        x = self._compensate(measured, now)
        if not np.all(np.isfinite(x)):
            x = measured
        held = x[3:6] if self.prev_command is None else self.prev_command
        result, lin = self._plan(x, ref, held, self.plan)
        if not result.ok and self.relaxed is not None and lin is not None:
            self.failures += 1
            twin = self.relaxed
            twin._extended = self._extended
            relaxed, twin_lin = twin._plan(x, ref, held, self.plan)
            if relaxed.ok:
                status = f'fallback: soft rate bounds, {relaxed.status} ({result.status})'
                plan, lin, ok = relaxed.x[:self.n_dv], twin_lin, True
            else:
                plan, ok = self.shifted_plan(), False
                status = f'fallback (shifted plan: {relaxed.status})'
            fallback = True
        elif not result.ok:
            self.failures += 1
            plan, ok, fallback = self.shifted_plan(), False, True
            status = f'fallback (shifted plan: {result.status})'
        else:
            plan, ok, fallback, status = result.x[:self.n_dv], True, False, result.status
        command, attitude, torque, cost = self._outputs(x, held, plan, lin)
        finite = all(map(math.isfinite, np.concatenate((command, attitude, torque))))
        if not finite:  # never publish NaN: hold the rates, zero torque, start afresh
            command, attitude, torque = np.clip(measured[3:6], self._rate_lo, self._rate_hi), \
                measured[0:3].copy(), np.zeros(3)
            status = f'non-finite output replaced ({status})'
            self.reset()
        else:
            self.plan = plan if ok else self.shifted_plan()
            self.prev_command = command
            self.history.append((now, command.copy()))
            if self.identifier is not None and not self._echoed:
                # no echo from the autopilot: the command as it arrives there
                self.identifier.add_setpoint(now + self._link_delay, command)
        duals = result.y if result.ok and result.y is not None else self._no_duals
        active = int(np.count_nonzero(np.abs(duals) > self.qp.dual_zero))
        info = StepInfo(qp_time_s=result.step_time_s, status=status,
                        iterations=result.iterations, fallback_used=fallback,
                        no_solution=not ok, active_constraints=active,
                        guard_active=bool(abs(x[1]) > self.theta_guard),
                        predicted_attitude=attitude, predicted_rates=command, cost=cost)
        info.step_time_s = time.perf_counter() - start
        return torque, info

    def _linearization(self, x, held, plan):
        """
        Return z, w[k-1] and the maps at the states the shifted plan predicts.

        w[k-1] = W u[k-1] + tau W_dot omega reproduces the last command at this state,
        so dV = 0 holds it. The states 0..Np are x and the shifted plan's prediction.
        Returns (z, w[k-1], the free response, W^-1 (Np+1, 3, 3), the body rates there,
        tau W^-1 W_dot omega there).
        """
        theta = min(max(x[1], -self.theta_guard), self.theta_guard)
        w_now = euler_rate_matrix(x[0], theta)
        z = np.empty(6)
        z[0::2], z[1::2] = x[0:3], w_now @ x[3:6]
        w_dot_omega = euler_rate_derivative(np.array([x[0], theta, *x[2:6]]),
                                            self._coefficients, self._jacobian)[0]
        w_prev = w_now @ held + self.tau * w_dot_omega
        zeta = np.zeros(self.n_extended)
        zeta[:6] = z
        if self._extended is not None:   # the lag states and the commands in the dead time
            lag, buffers = self._extended
            zeta[6:9] = w_now @ lag + self.tau * w_dot_omega
            offset = 9
            for axis, buffer in enumerate(buffers):
                for j, command in enumerate(buffer):
                    zeta[offset + j] = (w_now @ command + self.tau * w_dot_omega)[axis]
                offset += len(buffer)
        free = self.free_state @ zeta + self.free_input @ w_prev
        shifted = np.zeros(self.n_dv)
        shifted[:-3] = plan[3:]
        guess = (free + self.h @ shifted).reshape(self.np_, 6)
        angles = np.vstack((x[0:3], guess[:, 0::2]))                      # (Np + 1, 3)
        euler_rates = np.vstack((z[1::2], guess[:, 1::2]))
        thetas = np.clip(angles[:, 1], -self.theta_guard, self.theta_guard)
        w_inv = euler_rate_matrix_inverse(angles[:, 0], thetas)           # (Np + 1, 3, 3)
        rates = matvec(w_inv, euler_rates)
        rates[0] = x[3:6]
        states = np.hstack((angles[:, 0:1], thetas[:, None], angles[:, 2:3], rates))
        # tau W^-1 W_dot omega along the horizon (only the commands' rows 0..Nc-1 use it)
        w_dot = euler_rate_derivative(states[:self.nc], self._coefficients, self._jacobian)
        correction = self.tau * matvec(w_inv[:self.nc], w_dot)
        return z, w_prev, free, w_inv, rates, correction

    def _plan(self, x, ref, held, plan):
        """Write and solve this step's QP; return (QPResult, linearization or None)."""
        _, w_prev, free, w_inv, rates, correction = lin = self._linearization(x, held, plan)
        # the reference trajectory: from the attitude now to the setpoint in reference_time
        # per axis, the outer loop's bandwidth kept below the rate loop's
        gap = x[0:3] - ref
        desired = self.z_desired.reshape(self.np_, 6)
        desired[:, 0::2] = ref + gap * self._reference_decay
        speed = np.divide(-gap, self.reference_time, out=np.zeros(3),
                          where=self.reference_time > 0.0)
        desired[:, 1::2] = speed * self._reference_decay
        error = free - self.z_desired
        self.q_vector[:self.n_dv] = self.weighted_h @ error
        nc, n_dv = self.nc, self.n_dv
        # the command at k+j: omega_cmd_j = W^-1_j (w[k-1] + sum_{l<=j} dv_l) - correction_j
        cmd_matrix = np.zeros((3 * nc, n_dv))
        cmd_offset = matvec(w_inv[:nc], np.broadcast_to(w_prev, (nc, 3))) - correction[:nc]
        for j in range(nc):
            cmd_matrix[3 * j:3 * j + 3, :3 * (j + 1)] = np.tile(w_inv[j], (1, j + 1))
        cmd_offset = cmd_offset.reshape(-1)
        # the body rates at k+i, i = 1..Np: W^-1_i (free rates + H_rates dV)
        free_rates = free.reshape(self.np_, 6)[:, 1::2]
        rate_matrix = np.einsum('iab,ibj->iaj', w_inv[1:], self.h_rates).reshape(-1, n_dv)
        rate_offset = matvec(w_inv[1:], free_rates).reshape(-1)
        self._fill(cmd_matrix, rate_matrix)
        self.lower[self.rows_input] = np.tile(self._rate_lo, nc) - cmd_offset
        self.upper[self.rows_input] = np.tile(self._rate_hi, nc) - cmd_offset
        self.lower[self.rows_rate_lo] = np.tile(self._rate_lo, self.np_) - rate_offset
        self.upper[self.rows_rate_hi] = np.tile(self._rate_hi, self.np_) - rate_offset
        if self.soft:
            self.upper[self.rows_rate_lo] = INFINITY
            self.lower[self.rows_rate_hi] = -INFINITY
        else:
            self.upper[self.rows_rate_lo] = np.tile(self._rate_hi, self.np_) - rate_offset
        # omega_cmd_j - omega_j within what the torque allows (omega_0 is the state's)
        start_matrix = np.zeros((3 * nc, n_dv))
        start_matrix[3:] = rate_matrix[:3 * (nc - 1)]
        start_offset = np.concatenate((x[3:6], rate_offset[:3 * (nc - 1)]))
        low, high = rate_change_bounds(self.tau_total, self.ts, self.torque_min,
                                       self.torque_max, self._inertia, rates[:nc])
        self.a_dense[self.rows_change, :n_dv] = cmd_matrix - start_matrix
        self.lower[self.rows_change] = low.reshape(-1) - (cmd_offset - start_offset)
        self.upper[self.rows_change] = high.reshape(-1) - (cmd_offset - start_offset)
        sane = (np.all(np.abs(self.q_vector) < MAX_QP_DATA)
                and np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper)))
        if not sane:
            return QPResult(None, None, 'QP data out of range', False, 0, 0.0), None
        self.qp.update(q=self.q_vector, lower=self.lower, upper=self.upper,
                       a_dense=self.a_dense)
        return self.qp.solve(), lin

    def _outputs(self, x, held, plan, lin):
        """Return the rate command, the attitude at the lookahead, the torque and the cost."""
        if lin is None:  # no usable QP data: hold the last command
            return (np.clip(held, self._rate_lo, self._rate_hi), x[0:3].copy(),
                    np.zeros(3), 0.0)
        z, w_prev, free, w_inv, rates, correction = lin
        w_first = w_prev + plan[:3]
        command = np.clip(w_inv[0] @ w_first - correction[0], self._rate_lo, self._rate_hi)
        trajectory = np.vstack((z, (free + self.h @ plan).reshape(self.np_, 6)))
        inputs = w_prev + np.cumsum(plan.reshape(self.nc, 3), axis=0)
        # for diagnostics and tests: z at k..k+Np (k: the compensated state), the planned
        # commands omega_cmd at k..k+Nc-1, and the attitudes W, W^-1 were evaluated at
        self.trajectory = trajectory
        self.planned_commands = matvec(w_inv[:self.nc], inputs) - correction[:self.nc]
        self.linearization = lin
        attitude = self._along(trajectory[:, 0::2], self.lookahead)
        rate_next = self._a * x[3:6] + (1.0 - self._a) * command
        rate_dot = (rate_next - x[3:6]) / self.ts
        torque = self._inertia * (rate_dot - gyroscopic_coupling(x[3:6], self._inertia))
        torque = np.clip(torque, self.torque_min, self.torque_max)
        response = free + self.h @ plan - self.z_desired
        cost = float(response @ (self.q_bar * response) + plan @ (self.r_bar * plan))
        return command, attitude, torque, cost

    def _along(self, angles, lookahead_s):
        """Return the angles lookahead_s along the trajectory (linear; the end beyond it)."""
        position = min(lookahead_s / self.ts, float(self.np_))
        index = min(int(position), self.np_ - 1)
        fraction = position - index
        return angles[index] + fraction * (angles[index + 1] - angles[index])
