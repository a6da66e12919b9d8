"""
Constrained incremental MPC: FLMPC (paper), LMPC at hover, and AMPC (re-linearized).

All three share one QP layout, solved by one persistent solver (DAQP or OSQP):

    y = (dV, s),  dV = (d[k], ..., d[k+Nc-1]) input increments (3 each),
                  s  = 3 rate slacks, one per axis (soft rate bounds only)
    min  dV'(H'QH + R)dV + 2 dV'(H'Q)(free - Z_d) + rho (s's + 2 sum(s))
    s.t. input rows   (3 Nc):  bounds on the input at k+j, j = 0..Nc-1
         rate rows    (3 Np):  bounds on the body rates at k+i, i = 1..Np (+- s)
         slack rows   (3):     s >= 0

where the prediction is Z = free + H dV (free = P dz + I_bar z for the velocity
form). The linear penalty on s makes it an exact penalty: the rate bounds hold
exactly whenever they can, and the QP never becomes infeasible through them.
The classes here hold the law; the per-step loops are compiled kernels (``kernels``).
"""

import time

from flmpc_ros.core.controllers.base import AttitudeController, StepInfo
from flmpc_ros.core.controllers.kernels import (
    box_qp_kernel, condense_kernel, flmpc_qp_kernel, step_outputs_kernel)
from flmpc_ros.core.controllers.qp import (
    DenseActiveSetQP, INFINITY, osqp_settings, PersistentQP, QPResult)
from flmpc_ros.core.estimator import InertiaEstimator, rate_bounds_with_margin
from flmpc_ros.core.feedback import FeedbackLinearization
from flmpc_ros.core.model import affine_model_kernel, dynamics_coefficients
from flmpc_ros.core.prediction import hover_linearization, incremental_prediction
from flmpc_ros.core.prediction import target_system, zoh
import numpy as np
from scipy.linalg import expm

MAX_QP_DATA = 1e20  # |q| beyond this means the state is far outside the model's range
# Structural non-zeros of W^-1(phi, theta) = [[1, 0, -s_t], [0, c_p, s_p c_t], [0, -s_p, c_p c_t]].
W_INV_PATTERN = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0]])


class IncrementalMPC(AttitudeController):
    """The shared QP machinery; subclasses supply the model and the constraint maps."""

    weight_prefix = ''
    rate_rows = np.array([3, 4, 5])  # where the body rates sit in the predicted state
    uses_estimator = False  # whether the model follows the online estimate (docs/estimator.md)

    def __init__(self, settings, quad):
        super().__init__(settings, quad)
        self.ts = settings['ts']
        # the online estimate of 1/I (None: the nominal model, the paper's law unchanged);
        # a relaxed twin shares its parent's and does not learn (see _relaxed_twin)
        self.estimator = InertiaEstimator(settings, quad) \
            if settings['estimator'] != 'none' and self.uses_estimator else None
        self._learns = True
        self.manual_margin = settings['rate_margin']
        self.estimator_time_s = 0.0  # the last step's time in the estimator
        self._identity_m, self._no_input = np.eye(3), np.zeros(3)
        self.np_ = settings['prediction_horizon']
        self.nc = settings['control_horizon']
        self.soft = settings['rate_constraint'] == 'soft'
        self.rho = settings['rate_slack_weight']
        stage, terminal = settings[f'{self.weight_prefix}.q'], settings[f'{self.weight_prefix}.s']
        self.q_bar = np.concatenate((np.tile(stage, self.np_ - 1), terminal))
        self.r_bar = np.tile(settings[f'{self.weight_prefix}.r'], self.nc)
        self.rate_min, self.rate_max = settings['rate_min'], settings['rate_max']
        self.n_dv = 3 * self.nc
        self.n_var = self.n_dv + (3 if self.soft else 0)
        self.cumulative = np.kron(np.tril(np.ones((self.nc, self.nc))), np.eye(3))
        self._layout_rows()
        self.reset()

    # ----- set-up -------------------------------------------------------------------------

    def _layout_rows(self):
        n_rate = 3 * self.np_
        self.rows_input = slice(0, self.n_dv)
        self.rows_rate_lo = slice(self.n_dv, self.n_dv + n_rate)
        self.rows_rate_hi = slice(self.n_dv + n_rate, self.n_dv + 2 * n_rate) if self.soft \
            else self.rows_rate_lo
        self.n_rows = self.rows_rate_hi.stop + (3 if self.soft else 0)
        self.a_dense = np.zeros((self.n_rows, self.n_var))
        self.lower = np.full(self.n_rows, -INFINITY)
        self.upper = np.full(self.n_rows, INFINITY)
        if self.soft:
            axis_of_row = np.tile(np.eye(3), (self.np_, 1))
            self.a_dense[self.rows_rate_lo, self.n_dv:] = axis_of_row
            self.a_dense[self.rows_rate_hi, self.n_dv:] = -axis_of_row
            self.a_dense[self.n_rows - 3:, self.n_dv:] = np.eye(3)
            self.lower[self.n_rows - 3:] = 0.0

    def _set_prediction_model(self, p, i_bar, h):
        """Store Z = P dz + I_bar z + H dV and the cost terms that follow from it."""
        # column-major: the kernels' sums run down the columns (see free_response_kernel)
        self.p, self.i_bar, self.h = np.asfortranarray(p), np.asfortranarray(i_bar), h
        n = p.shape[1]
        # the free response Z_free = P_free (z - z_prev) + I_bar z + drift and Z_free - Z_d
        self.p_free, self.drift = self.p, np.zeros(self.np_ * n)
        self._free, self._free_error = np.empty(self.np_ * n), np.empty(self.np_ * n)
        self._response = np.empty(self.np_ * n)
        self.n_state = n
        self.h_rates = h.reshape(self.np_, n, self.n_dv)[:, self.rate_rows, :]
        weighted = h.T * self.q_bar  # H' Q_bar
        self.hessian = np.zeros((self.n_var, self.n_var))
        self.hessian[:self.n_dv, :self.n_dv] = weighted @ h + np.diag(self.r_bar)
        if self.soft:
            self.hessian[self.n_dv:, self.n_dv:] = self.rho * np.eye(3)
        self.weighted_h = np.asfortranarray(weighted)

    def _fill(self, c_input, c_rate):
        """Write the constraint coefficients of dV into the dense A."""
        if c_input is not None:
            self.a_dense[self.rows_input, :self.n_dv] = c_input
        if c_rate is not None:
            self.a_dense[self.rows_rate_lo, :self.n_dv] = c_rate
            if self.soft:
                self.a_dense[self.rows_rate_hi, :self.n_dv] = c_rate

    def _setup_solver(self, input_mask, rate_mask, hessian_mask=None, matrices_change=True):
        """Set the solver up once (OSQP: with the structural patterns of A and P)."""
        a_mask = self.a_dense != 0.0
        a_mask[self.rows_input, :self.n_dv] |= input_mask
        a_mask[self.rows_rate_lo, :self.n_dv] |= rate_mask
        a_mask[self.rows_rate_hi, :self.n_dv] |= rate_mask
        if hessian_mask is None:
            hessian_mask = self.hessian != 0.0
        self.q_vector = np.zeros(self.n_var)
        if self.soft:
            self.q_vector[self.n_dv:] = self.rho
        if self.settings['solver'] == 'daqp':
            self.qp = DenseActiveSetQP(self.hessian, self.q_vector, self.a_dense, self.lower,
                                       self.upper, self.settings['daqp.iter_limit'],
                                       matrices_change)
        else:
            self.qp = PersistentQP(self.hessian, hessian_mask, self.a_dense, a_mask,
                                   self.q_vector, self.lower, self.upper,
                                   osqp_settings(self.settings))
        self._bind_kernel_terms()

    def _bind_kernel_terms(self):
        """Group the arrays the step's two kernels read and write; all are updated in place."""
        self._prediction = (self.p_free, self.i_bar, self.drift, self.weighted_h)
        self._buffers = (self._free, self._free_error, self.q_vector)
        self._torque_limits = (self.torque_min, self.torque_max)
        self._cost_terms = (self.h, self._free, self._free_error, self.q_bar, self.r_bar)
        # active constraints: the rows at a bound, not the slacks' s >= 0
        self._counted_rows = self.n_rows - 3 if self.soft else self.n_rows
        self._no_duals = np.zeros(self.n_rows)  # a failed solve: none counted
        self.relaxed = self._relaxed_twin()

    def _relaxed_twin(self):
        """
        Build the same controller with soft rate bounds, the fallback's first resort.

        Built now, not at the first failure, so that a failing step does not also pay
        for a construction. None when the bounds are soft already.
        """
        if self.soft:
            return None
        twin = type(self)(self.settings.replace(rate_constraint='soft'), self.quad)
        if self.estimator is not None:  # one estimate, learnt by the parent only
            twin.estimator, twin._learns, twin._parent = self.estimator, False, self
        return twin

    def _limits_and_bounds(self, inputs_min, inputs_max):
        """
        Return the bounds: U or u limits, and rate limits backed off by ``rate_margin``.

        Keeps the configured limits (4, 3) in ``_limits``, which the estimator writes the
        bounds from. Without a margin the rate rows hold the configured bounds themselves.
        """
        self._limits = np.array([self.torque_min, self.torque_max, self.rate_min,
                                 self.rate_max])
        rate_lo, rate_hi = self.rate_min, self.rate_max
        if np.any(self.manual_margin > 0.0):
            rate_lo, rate_hi = rate_bounds_with_margin(rate_lo, rate_hi, self.manual_margin)
        return np.array([inputs_min, inputs_max, rate_lo, rate_hi])

    # ----- the model-error estimate -------------------------------------------------------

    def _use_estimate(self, x, correct_input: bool = True):
        """Learn from this state's rates (the parent), then use the estimate in the model."""
        begin = time.perf_counter()
        correct = correct_input and self.prev_input is not None and self._scale_inputs
        if self._learns:
            coupling = self.estimator.step_into(
                x, self._limits, self._scale_inputs, self._bounds, self._model_inertia,
                self._previous_m(), self.prev_input if correct else self._no_input, correct)
        else:  # a relaxed twin: the model its parent uses this step, nothing learnt
            self._model_inertia[:] = self._parent._model_inertia
            self._bounds[:] = self._parent._bounds
            coupling = None
        self._model_changed(coupling)
        self.estimator_time_s = time.perf_counter() - begin

    def _previous_m(self):
        return self._identity_m  # v is the torque: nothing to restate

    def _model_changed(self, coupling):
        """Pass the estimated inertia (in ``_model_inertia``) to what is not updated in place."""

    def _hold(self, torque):
        if self.estimator is not None and self._learns:
            self.estimator.hold(torque)

    def estimator_report(self) -> dict:
        """Return the estimate, its uncertainty, convergence, samples and the margin in use."""
        if self.estimator is None:
            return {'estimator': 'none' if self.uses_estimator else f'not used by {self.name}',
                    'rate_margin': self.margin.tolist()}
        report = self.estimator.report()
        report['step_time_s'] = self.estimator_time_s
        return report

    def reset_estimator(self):
        """Return the estimate to the nominal model (its prior) and use it from now on."""
        if self.estimator is None:
            return
        self.estimator.reset()
        self._use_estimate(np.zeros(6), correct_input=False)  # no sample pending: no update
        self.estimator.forget_sample()

    @property
    def margin(self) -> np.ndarray:
        """Return the back-off of the rate bounds in use, rad/s per axis."""
        if not hasattr(self, '_limits'):  # a subclass with bounds of its own
            return np.zeros(3)
        return self.rate_max - self._bounds[3]

    # ----- the step -----------------------------------------------------------------------

    def reset(self):
        self.prev_state = None   # z[k-1] or x[k-1]
        self.prev_input = None   # v[k-1] or U[k-1]
        self.plan = np.zeros(self.n_dv)
        self._yaw_unwrapped = None
        self._guard_active = False  # FLMPC's theta guard, set by each step's _linearize
        if self.estimator is not None and self._learns:
            # a restart (a gap in the states): keep what was learnt, never pair across it
            self.estimator.forget_sample()

    def step(self, state, reference):
        start = time.perf_counter()
        x, ref = self._prepare(state, reference)
        if self.estimator is not None:
            self._use_estimate(x)
        current, desired = self._linearize(x, ref)
        first_step = self.prev_state is None
        if first_step:  # as if one period of zero torque had led here; the kernel sets v[k-1]
            self.prev_state, self.prev_input = self._state_before(current), np.empty(3)
        data_sane = self._write_qp(current, desired, first_step)
        if data_sane:
            self.qp.update(q=self.q_vector, lower=self.lower, upper=self.upper,
                           p_dense=self._hessian_update(),
                           a_dense=self.a_dense if self.a_changes else None)
            result = self.qp.solve()
        else:  # a state far outside the model's range: never hand the solver garbage
            result = QPResult(None, None, 'QP data out of range', False, 0, 0.0)
        if result.ok:
            plan, status = result.x[:self.n_dv], result.status
        elif data_sane and self.relaxed is not None:
            self.failures += 1
            torque, info = self._solve_relaxed(x, ref, result, start)
            self._hold(torque)
            return torque, info
        else:
            self.failures += 1
            plan = self.shifted_plan()
            status = f'fallback ({result.status})'
        torque, next_input, attitude, rates = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
        duals = result.y if result.ok else self._no_duals
        finite, cost, active = step_outputs_kernel(
            self.prev_input, plan, self._input_maps, self._torque_limits,
            (torque, next_input, self._response, attitude, rates), self._cost_terms,
            (x, *self._setpoint_form, self.rate_min, self.rate_max), duals, self._counted_rows,
            self.qp.dual_zero)
        if not finite:  # never return NaN: the kernel gave the zero torque, clamped
            status = f'non-finite torque replaced by zero ({status})'
        info = StepInfo(
            qp_time_s=result.step_time_s, status=status, iterations=result.iterations,
            active_constraints=active,
            fallback_used=not result.ok, no_solution=not result.ok,
            guard_active=self._guard_active,
            predicted_attitude=attitude, predicted_rates=rates, cost=cost)
        if data_sane and finite:
            self.prev_input = next_input
            self.prev_state, self.plan = current, plan
        else:
            self.reset()  # the memory is unusable: start afresh from the next state
        self._hold(torque)
        info.step_time_s = time.perf_counter() - start
        return torque, info

    def _solve_relaxed(self, x, ref, failed: QPResult, start: float):
        """
        Answer a failed hard-bound QP with the soft-bound twin, from this step's memory.

        A state already outside the rate bounds (a gust, a delayed loop overshooting)
        makes the hard QP infeasible at every step until the rates are back, and the
        shifted previous plan alone would keep pushing the way it pushed. The exact
        penalty brings the rates back within the bounds as fast as the torque allows,
        and equals the hard solution wherever that exists. Only if the twin fails as
        well does the shifted plan apply (the twin's own fallback).
        """
        twin = self.relaxed
        # x and ref are prepared (yaw unwrapped): the twin's _prepare leaves them as they are
        twin._yaw_unwrapped = self._yaw_unwrapped
        twin.prev_state, twin.prev_input, twin.plan = self.prev_state, self.prev_input, self.plan
        torque, info = twin.step(x, ref)  # with an estimator: the model this step already uses
        self.prev_state, self.prev_input, self.plan = twin.prev_state, twin.prev_input, twin.plan
        if self.prev_state is None:  # the twin reset its memory
            self.reset()
        info.status = f'fallback: soft rate bounds, {info.status} ({failed.status})'
        info.fallback_used = True
        info.qp_time_s += failed.step_time_s
        info.iterations += failed.iterations
        info.step_time_s = time.perf_counter() - start
        return torque, info

    def _hessian_update(self):
        return None  # constant unless the model is re-linearized

    def _set_backward_step(self, ad, bd):
        """Keep A_d^-1 and B_d: the state one period back under a known input."""
        self._ad_inverse, self._bd = np.linalg.inv(ad), bd

    def _state_before(self, current):
        """
        Return z[k-1] with z[k] = A_d z[k-1] + B_d v[k-1], v[k-1] that of zero torque.

        The velocity form reads z[k] - z[k-1] - A_d (z[k-1] - z[k-2]) as the effect of a
        disturbance. Taking z[k-1] = z[k] on a first step (the start, or a restart after
        a state gap) claims one wherever the rates are not zero: against a plant that
        follows the predictions (an autopilot tracking the attitude and rate targets)
        that claim never went away, a lasting offset of up to 0.2 rad after a restart.
        """
        with np.errstate(all='ignore'):  # an absurd state: the kernel's data check refuses it
            held = self._zero_torque_input(current)
            return self._ad_inverse @ (current - self._bd @ held)

    def _zero_torque_input(self, current):
        return np.zeros(3)  # the input is the torque itself

    def shifted_plan(self):
        """Return the previous plan moved on by one step, with a zero last move."""
        shifted = np.empty(self.n_dv)
        shifted[:-3] = self.plan[3:]
        shifted[-3:] = 0.0
        return shifted

    def seed(self, state, applied_torque):
        """
        Set the memory as if ``applied_torque`` had been held over the period up to ``state``.

        For an open-loop replay (flmpc-replay): the next ``step(state, ...)`` then builds on
        the input the vehicle really received (v[k-1] or U[k-1]), not on its own output.
        """
        current = self._linearize(self._prepare(state, np.zeros(3))[0], np.zeros(3))[0]
        held = self._input_of_torque(current, np.asarray(applied_torque, dtype=float))
        self.prev_state, self.prev_input = self._ad_inverse @ (current - self._bd @ held), held

    def _input_of_torque(self, current, torque):
        return torque  # the input is the torque itself


class FLMPC(IncrementalMPC):
    """The paper's feedback-linearization MPC: a linear MPC on v, mapped to torque."""

    name = 'flmpc'
    weight_prefix = 'flmpc'
    rate_rows = np.array([1, 3, 5])  # Euler-angle rates in z
    uses_estimator = True  # in U = I M^-1 (v - N), N's coupling and u_lim = U_lim / I

    def __init__(self, settings, quad):
        self.fl = FeedbackLinearization(quad, settings['fl_gains'],
                                        np.deg2rad(settings['theta_guard_deg']),
                                        settings['theta_guard_mode'])
        self.exact = settings['constraint_mode'] == 'exact'
        self.along_horizon = settings['mn_along_horizon']
        super().__init__(settings, quad)
        self._inertia = quad.inertia  # the property builds a new array at every call
        self._setpoint_form = (True, self.fl.theta_guard)  # the predicted state is z
        self.u_min = self.torque_min / quad.inertia
        self.u_max = self.torque_max / quad.inertia
        self._bounds = self._limits_and_bounds(self.u_min, self.u_max)
        # the estimate enters U = I M^-1 (v - N), the coupling in N and u_lim = U_lim / I
        self._model_inertia, self._scale_inputs = self._inertia, True
        a, b = target_system(settings['fl_gains'])
        ad, bd = zoh(a, b, self.ts)
        self._set_prediction_model(*incremental_prediction(ad, bd, self.np_, self.nc))
        self._set_backward_step(ad, bd)
        self.tril = np.tril(np.ones((self.nc, self.nc)))
        # along the horizon: the states predicted by the last plan shifted by one step
        # H @ shifted_plan() = this @ plan; column-major, as the kernel reads it
        self._h_shifted = np.asfortranarray(self.h @ np.eye(self.n_dv, k=3))
        self._horizon_states = np.empty((self.np_ + 1, 6))
        self._horizon_maps = (np.empty((self.np_ + 1, 3)), np.empty((self.np_ + 1, 3, 3)),
                              np.empty((self.np_ + 1, 3, 3)))
        if self.exact:
            input_mask = np.kron(self.tril, W_INV_PATTERN) != 0
            rate_mask = np.einsum('ab,ibj->iaj', W_INV_PATTERN, np.abs(self.h_rates))
            rate_mask = rate_mask.reshape(3 * self.np_, self.n_dv) != 0
        else:
            self._fill(self.cumulative, self.h_rates.reshape(3 * self.np_, self.n_dv))
            input_mask = self.cumulative != 0
            rate_mask = self.h_rates.reshape(3 * self.np_, self.n_dv) != 0
        self._setup_solver(input_mask, rate_mask, matrices_change=self.exact)

    def _zero_torque_input(self, current):
        return self.fl.maps(current)[0]  # v = N + M U / I at U = 0 (as the kernel writes it)

    def _input_of_torque(self, current, torque):
        return self.fl.virtual_input(current, torque)  # v = N + M U / I

    def _previous_m(self):
        return self._horizon_maps[1][0]  # M at z[k-1], from the last step's kernel

    def _model_changed(self, coupling):
        if coupling is None:  # a relaxed twin: its parent's
            coupling = self._parent.fl.coupling
        self.fl.inertia, self.fl.coupling = self._inertia, coupling
        self._fl_terms = (self.fl.theta_guard, self.fl.gains, coupling)

    def _linearize(self, x, ref):
        z = self.fl.to_z(x)  # refuses what the guard mode refuses, with a ValueError
        self._guard_active = bool(abs(z[2]) > self.fl.theta_guard)
        return z, np.array([ref[0], 0.0, ref[1], 0.0, ref[2], 0.0])

    def _bind_kernel_terms(self):
        super()._bind_kernel_terms()
        self.a_changes = self.exact
        self._input_maps = self._horizon_maps + (self._inertia,)  # the maps at k: row 0
        self._fl_terms = (self.fl.theta_guard, self.fl.gains, self.fl.coupling)
        self._constraint_terms = (self.exact, self.h_rates, self._bounds,
                                  self.rows_rate_lo.start, self.rows_rate_hi.start)
        self._qp_terms = (self.a_dense, self.lower, self.upper, INFINITY, MAX_QP_DATA)

    def _write_qp(self, z, desired, first_step):
        """
        Write this step's QP: N, M, M^-1 for the inputs at k+j and the rates at k+i.

        Held at the current state, or evaluated along the trajectory predicted from
        the previous plan shifted by one step (the paper's M[k+i-1], N[k+i-1]); then
        the exact rows (u_min <= M^-1 (v - N) <= u_max, omega_min <= M^-1 Omega_dot <=
        omega_max) or the paper's boxes (eq. 30-31). One kernel: ``flmpc_qp_kernel``.
        """
        horizon = (self.along_horizon, self._h_shifted, self.plan, self._horizon_states)
        return flmpc_qp_kernel(z, self.prev_state, desired, self._prediction, self._buffers,
                               horizon, self._fl_terms, self._horizon_maps, first_step,
                               self.prev_input, self._constraint_terms, self._qp_terms)


class LMPC(IncrementalMPC):
    """Linear MPC on the plant linearized at hover; bounds on U and omega applied directly."""

    name = 'lmpc'
    weight_prefix = 'lmpc'
    uses_estimator = False  # its fixed hover model is the point of LMPC (docs/estimator.md)

    def __init__(self, settings, quad):
        super().__init__(settings, quad)
        self._bounds = self._limits_and_bounds(self.torque_min, self.torque_max)
        self._model_inertia, self._scale_inputs = quad.inertia, False
        self._identity_maps = (np.zeros((1, 3)), np.eye(3)[None], np.eye(3)[None], np.ones(3))
        self._setpoint_form = (False, 0.0)  # the predicted state is x itself
        self._build_model()

    def _build_model(self):
        ad, bd = zoh(*hover_linearization(self.quad.inertia), self.ts)
        self._set_prediction_model(*incremental_prediction(ad, bd, self.np_, self.nc))
        self._set_backward_step(ad, bd)
        c_rate = self.h_rates.reshape(3 * self.np_, self.n_dv)
        self._fill(self.cumulative, c_rate)
        self._setup_solver(self.cumulative != 0, c_rate != 0, matrices_change=False)

    def _linearize(self, x, ref):
        return x, np.concatenate((ref, np.zeros(3)))

    def _bind_kernel_terms(self):
        super()._bind_kernel_terms()
        self.a_changes = False
        self._input_maps = self._identity_maps  # the input is the torque itself
        self._constraint_terms = (self._bounds, self.nc, self.rows_rate_lo.start,
                                  self.rows_rate_hi.start)
        self._qp_terms = (self.lower, self.upper, INFINITY, MAX_QP_DATA)

    def _write_qp(self, x, desired, first_step):
        """Write this step's QP: U_lim - U[k-1] on the inputs, omega_lim - free rates."""
        return box_qp_kernel(x, self.prev_state, desired, self._prediction, self._buffers,
                             first_step, self.prev_input, self._constraint_terms,
                             self._qp_terms)


class AMPC(LMPC):
    """
    Successive-linearization MPC: the model is re-linearized at (x[k], U[k-1]) every step.

    The affine model x' ~ f0 + A (x - x[k]) + B (U - U[k-1]) is discretized exactly
    (ZOH, one matrix exponential of [[A, B, f0], [0, 0, 0]]); the prediction is
    X = x[k] + sum_l Ad^l d + H dU, with dU the increments from U[k-1]. Only the
    values of P and A change in OSQP; their patterns are dense and fixed.
    """

    name = 'ampc'
    weight_prefix = 'ampc'
    uses_estimator = True  # re-linearized at every step: with the estimated inertia

    def _model_changed(self, coupling):
        self._coefficients = dynamics_coefficients(self._model_inertia)

    def _build_model(self):
        self.augmented = np.zeros((10, 10))
        self._coefficients = dynamics_coefficients(self.quad.inertia)
        self._zero_torque = np.zeros(3)
        ad, bd = zoh(*hover_linearization(self.quad.inertia), self.ts)
        self._set_prediction_model(*incremental_prediction(ad, bd, self.np_, self.nc))
        self._set_backward_step(ad, bd)  # unused: no velocity-form term (next line)
        # the affine model's prediction is absolute: no velocity-form term, a drift instead
        self.p_free = np.zeros_like(self.p_free)
        # H and H' Q_bar are updated in place every step (see condense_kernel)
        self._fill(self.cumulative, self.h_rates.reshape(3 * self.np_, self.n_dv))
        dense = np.ones((self.n_var, self.n_var), dtype=bool)
        if self.soft:
            dense[:self.n_dv, self.n_dv:] = dense[self.n_dv:, :self.n_dv] = False
        self._setup_solver(self.cumulative != 0, np.ones((3 * self.np_, self.n_dv), dtype=bool),
                           hessian_mask=dense)

    def _linearize(self, x, ref):
        torque = self._zero_torque if self.prev_input is None else self.prev_input
        affine_model_kernel(x, torque, self._coefficients, self.augmented[:6])
        phi = expm(self.augmented * self.ts)
        condense_kernel(phi, self.q_bar, self.r_bar, self.h, self.drift,
                        self.weighted_h, self.hessian, self.a_dense, self.rows_rate_lo.start,
                        self.rows_rate_hi.start)
        return x, np.concatenate((ref, np.zeros(3)))

    def _bind_kernel_terms(self):
        super()._bind_kernel_terms()
        self.a_changes = True  # the rate rows follow the re-linearized model

    def _hessian_update(self):
        return self.hessian
