"""
Nonlinear MPC peers for the benchmark: do-mpc (IPOPT) and a direct CasADi NMPC.

They are not part of the package's control core: they exist so that ``flmpc-bench``
can compare FLMPC against NMPC written by other people (do-mpc) and against the
standard direct formulation (CasADi, multiple shooting, IPOPT). Both optimise the
same nonlinear model (``model.attitude_dynamics``, evaluated with CasADi symbols),
over the same horizon Np and step Ts, with the same bounds |U| <= U_max and
|omega| <= omega_max, and with weights comparable to FLMPC's:

- stage cost on (phi, phi_dot, theta, theta_dot, psi, psi_dot) with FLMPC's Q and a
  terminal cost with S (the Euler rates are computed from omega through W);
- a cost on the torque increments dU with R_U = R_v / I^2, which is FLMPC's R on
  dv = M dU / I at hover.

do-mpc and CasADi are bench-only dependencies (requirements-bench.txt); this module
imports them when a peer is built.
"""

import time

from flmpc_ros.core.controllers.base import AttitudeController, StepInfo
from flmpc_ros.core.model import attitude_dynamics, euler_rate_entries
import numpy as np

PEER_NAMES = ('dompc', 'casadi')


def _casadi():
    try:
        import casadi
    except ImportError as error:
        raise ValueError('the NMPC peers need casadi (pip install -r requirements-bench.txt)') \
            from error
    if hasattr(casadi.GlobalOptions, 'setNumpyMode'):
        casadi.GlobalOptions.setNumpyMode(-1)  # keep 3.7 behaviour, without the warning
    return casadi


def _peer_weights(settings, quad):
    """Return (Q on z, S on z, R on dU) comparable to FLMPC's weights."""
    r_u = settings['flmpc.r'] / quad.inertia ** 2
    return settings['flmpc.q'], settings['flmpc.s'], r_u


def _euler_rates(casadi, x):
    """Return (phi_dot, theta_dot, psi_dot) of state x through W."""
    phi, theta = x[0], x[1]
    w01, w02, w11, w12, w21, w22 = euler_rate_entries(casadi.sin(phi), casadi.cos(phi),
                                                      casadi.sin(theta), casadi.cos(theta))
    p, q, r = x[3], x[4], x[5]
    return p + w01 * q + w02 * r, w11 * q + w12 * r, w21 * q + w22 * r


def _stage_error(casadi, x, ref, weights):
    """Return the weighted squared error of z(x) from (ref, zero Euler rates)."""
    phi_d, theta_d, psi_d = _euler_rates(casadi, x)
    z_error = (x[0] - ref[0], phi_d, x[1] - ref[1], theta_d, x[2] - ref[2], psi_d)
    return sum(float(w) * e ** 2 for w, e in zip(weights, z_error))


def _rhs(casadi, quad):
    """Return a CasADi function f(x, u) of eq. 5."""
    x = casadi.SX.sym('x', 6)
    u = casadi.SX.sym('u', 3)
    rhs = casadi.vertcat(*attitude_dynamics([x[i] for i in range(6)], [u[i] for i in range(3)],
                                            quad.inertia, casadi.sin, casadi.cos))
    return casadi.Function('f', [x, u], [rhs])


IPOPT_OPTIONS = {'ipopt.print_level': 0, 'print_time': 0, 'ipopt.sb': 'yes',
                 'ipopt.tol': 1e-8, 'ipopt.max_iter': 200}


class CasadiNMPC(AttitudeController):
    """Multiple shooting, RK4 (4 substeps per Ts), IPOPT, warm-started from the last solution."""

    name = 'casadi'

    def __init__(self, settings, quad, substeps: int = 4):
        super().__init__(settings, quad)
        casadi = _casadi()
        self.ts, self.np_ = settings['ts'], settings['prediction_horizon']
        q_w, s_w, r_u = _peer_weights(settings, quad)
        f = _rhs(casadi, quad)
        xs = casadi.SX.sym('X', 6, self.np_ + 1)
        us = casadi.SX.sym('U', 3, self.np_)
        params = casadi.SX.sym('P', 6 + 3 + 3)  # x0, reference, U[k-1]
        x0, ref, u_prev = params[0:6], params[6:9], params[9:12]
        cost, shooting = 0, [xs[:, 0] - x0]
        h = self.ts / substeps
        for i in range(self.np_):
            x_next = xs[:, i]
            for _ in range(substeps):
                k1 = f(x_next, us[:, i])
                k2 = f(x_next + h / 2 * k1, us[:, i])
                k3 = f(x_next + h / 2 * k2, us[:, i])
                k4 = f(x_next + h * k3, us[:, i])
                x_next = x_next + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            shooting.append(xs[:, i + 1] - x_next)
            du = us[:, i] - (u_prev if i == 0 else us[:, i - 1])
            cost += sum(float(r_u[j]) * du[j] ** 2 for j in range(3))
            weights = s_w if i == self.np_ - 1 else q_w
            cost += _stage_error(casadi, xs[:, i + 1], ref, weights)
        variables = casadi.vertcat(casadi.reshape(xs, -1, 1), casadi.reshape(us, -1, 1))
        self.solver = casadi.nlpsol('nmpc', 'ipopt', {'x': variables, 'f': cost, 'p': params,
                                                      'g': casadi.vertcat(*shooting)},
                                    IPOPT_OPTIONS)
        self._bounds(settings)
        self.reset()

    def _bounds(self, settings):
        n_x, n_u = 6 * (self.np_ + 1), 3 * self.np_
        x_lo = np.tile(np.r_[[-np.inf] * 3, settings['rate_min']], self.np_ + 1)
        x_hi = np.tile(np.r_[[np.inf] * 3, settings['rate_max']], self.np_ + 1)
        x_lo[:6], x_hi[:6] = -np.inf, np.inf  # the measured state may sit outside the bounds
        self.lbx = np.r_[x_lo, np.tile(self.torque_min, self.np_)]
        self.ubx = np.r_[x_hi, np.tile(self.torque_max, self.np_)]
        self.n_x, self.n_u = n_x, n_u

    def reset(self):
        self.guess = None
        self.u_prev = np.zeros(3)
        self._yaw_unwrapped = None

    def step(self, state, reference):
        start = time.perf_counter()
        x, ref = self._prepare(state, reference)
        if self.guess is None:
            self.guess = np.r_[np.tile(x, self.np_ + 1), np.zeros(self.n_u)]
        result = self.solver(x0=self.guess, p=np.r_[x, ref, self.u_prev], lbx=self.lbx,
                             ubx=self.ubx, lbg=0, ubg=0)
        stats = self.solver.stats()
        solution = np.array(result['x']).ravel()
        ok = bool(stats['success']) and np.all(np.isfinite(solution))
        if ok:
            self.guess = self._shift(solution)
            torque = solution[self.n_x:self.n_x + 3]
        else:
            self.failures += 1
            torque = self.u_prev
        torque = np.clip(torque, self.torque_min, self.torque_max)
        self.u_prev = torque
        info = StepInfo(status=str(stats['return_status']), iterations=int(stats['iter_count']),
                        fallback_used=not ok, no_solution=not ok, cost=float(result['f']),
                        predicted_attitude=solution[6:9], predicted_rates=solution[9:12])
        info.step_time_s = info.qp_time_s = time.perf_counter() - start
        return torque, info

    def _shift(self, solution):
        xs = solution[:self.n_x].reshape(self.np_ + 1, 6)
        us = solution[self.n_x:].reshape(self.np_, 3)
        return np.r_[np.vstack((xs[1:], xs[-1:])).ravel(), np.vstack((us[1:], us[-1:])).ravel()]


class DoMpcNMPC(AttitudeController):
    """do-mpc's MPC on the continuous model, orthogonal collocation, IPOPT."""

    name = 'dompc'

    def __init__(self, settings, quad):
        super().__init__(settings, quad)
        casadi = _casadi()
        import warnings
        with warnings.catch_warnings():  # do-mpc warns about optional extras it cannot load
            warnings.simplefilter('ignore')
            import do_mpc
        q_w, s_w, r_u = _peer_weights(settings, quad)
        model = do_mpc.model.Model('continuous')
        x = model.set_variable('_x', 'x', (6, 1))
        u = model.set_variable('_u', 'u', (3, 1))
        ref = model.set_variable('_tvp', 'ref', (3, 1))
        model.set_rhs('x', casadi.vertcat(*attitude_dynamics(
            [x[i] for i in range(6)], [u[i] for i in range(3)], quad.inertia,
            casadi.sin, casadi.cos)))
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = settings['prediction_horizon']
        mpc.settings.t_step = settings['ts']
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = dict(IPOPT_OPTIONS)
        mpc.set_objective(lterm=_stage_error(casadi, x, ref, q_w),
                          mterm=_stage_error(casadi, x, ref, s_w))
        mpc.set_rterm(u=np.asarray(r_u).reshape(3, 1))
        mpc.bounds['lower', '_u', 'u'] = self.torque_min.reshape(3, 1)
        mpc.bounds['upper', '_u', 'u'] = self.torque_max.reshape(3, 1)
        rates_lo = np.r_[[-1e20] * 3, settings['rate_min']].reshape(6, 1)
        rates_hi = np.r_[[1e20] * 3, settings['rate_max']].reshape(6, 1)
        mpc.bounds['lower', '_x', 'x'] = rates_lo
        mpc.bounds['upper', '_x', 'x'] = rates_hi
        self._reference = np.zeros(3)
        template = mpc.get_tvp_template()

        def tvp(_t):
            template['_tvp', :, 'ref'] = self._reference.reshape(3, 1)
            return template
        mpc.set_tvp_fun(tvp)
        mpc.setup()
        self.mpc = mpc
        self.reset()

    def reset(self):
        self.started = False
        self._yaw_unwrapped = None

    def step(self, state, reference):
        start = time.perf_counter()
        x, ref = self._prepare(state, reference)
        self._reference = ref
        if not self.started:
            self.mpc.x0 = x.reshape(6, 1)
            self.mpc.set_initial_guess()
            self.started = True
        torque = np.array(self.mpc.make_step(x.reshape(6, 1))).ravel()
        stats = self.mpc.solver_stats
        ok = bool(stats['success']) and np.all(np.isfinite(torque))
        if not ok:
            self.failures += 1
            torque = np.zeros(3) if not np.all(np.isfinite(torque)) else torque
        torque = np.clip(torque, self.torque_min, self.torque_max)
        info = StepInfo(status=str(stats['return_status']), iterations=int(stats['iter_count']),
                        fallback_used=not ok, no_solution=not ok)
        info.step_time_s = info.qp_time_s = time.perf_counter() - start
        return torque, info


def make_peer(name, settings, quad):
    """Build the NMPC peer called ``name`` ('dompc' or 'casadi')."""
    if name == 'dompc':
        return DoMpcNMPC(settings, quad)
    if name == 'casadi':
        return CasadiNMPC(settings, quad)
    raise ValueError(f'unknown peer {name!r}; expected one of {PEER_NAMES}')
