"""
Recovery from any attitude and any spin: a supervisor around every controller.

FLMPC (and LMPC, AMPC, FLMPC on the autopilot plant) is a local law: its Euler-angle
feedback linearization is singular at theta = +-90 deg, its QP has no solution once the
rates are far beyond their bounds, and its prediction is poor there. The supervisor
hands the vehicle to a law that is almost globally stable on SO(3) with saturated
torque while the state is outside the region where the nominal law is valid and
feasible, and hands it back with hysteresis (docs/controller.md#recovery).

The recovery law (``RecoveryLaw``) is a detumble-then-quaternion law in the manner of
PX4's attitude controller:

- attitude: q_e = q^-1 q_d (body frame), the sign chosen so that w >= 0 (the shorter
  rotation, never an unwinding), rate setpoint omega_sp = 2 K_att vec(q_e), scaled
  (direction kept) into the rate bounds;
- rates: U_i = clip(I_i K_rate,i (omega_sp,i - omega_i), U_min,i, U_max,i). Far beyond
  the bounds the torque saturates against every rate: the kinetic energy
  1/2 omega' I omega falls at sum_i U_max,i |omega_i| (the gyroscopic terms do no work),
  which stops any spin in about |I omega| / U_max.

Entry (any of): |theta| (canonical) above ``pitch_entry_deg``; a body rate beyond
``rate_entry_factor`` times its bound; ``failure_streak`` steps in a row with no QP
solution (not even with soft rate bounds: the shifted plan flown); a
rotation to the reference above ``attitude_entry_rad`` (the MPC's Euler-angle path and its
rate bounds make a turn that large slower than the shortest rotation).
Hand-back (all of, for ``handback_dwell_s``): |theta| below ``pitch_handback_deg``, every
rate within ``rate_handback_factor`` times its bound, the rotation to the reference below
``handback_attitude_error_rad``, and a state no older than ``handback_max_state_age_s``
when the caller reports the state's age (``note_state_age``: the ROS node does, the
core's simulations do not and count as fresh). The nominal laws have far less delay
margin than the saturated recovery law: handed a vehicle on a late state stream they
build an oscillation the recovery law would not. The wrapped controller then restarts
from the state with the recovery torque as its last input (``seed``), and for
``handback_blend_s`` each torque step is limited to ``handback_torque_slew_nm_s`` Ts, the
inner memory re-seeded with what was applied. For flmpc_rate the output is body-rate
targets (within the autopilot's rate bounds, those RateFLMPC clips its commands to) and
the attitude they lead to one lookahead ahead; its inner controller restarts holding the
last rate target. The nominal path costs a few float comparisons per step.
"""

import math
import time

from flmpc_ros.core.controllers.base import (
    canonical_attitude, check_state_and_reference, HALF_PI, StepInfo, TWO_PI)
from flmpc_ros.core.model import (
    euler_quaternion, quaternion_conjugate, quaternion_product, quaternion_to_euler)
import numpy as np

RECOVERY = 'recovery'


def attitude_error(attitude, reference) -> tuple:
    """
    Return q_e = q^-1 q_d (x, y, z, w) with w >= 0: the body-frame shortest rotation.

    ``attitude``, ``reference``: Z-Y-X Euler (phi, theta, psi), any number of turns.
    """
    error = quaternion_product(quaternion_conjugate(euler_quaternion(*attitude)),
                               euler_quaternion(*reference))
    return error if error[3] >= 0.0 else (-error[0], -error[1], -error[2], -error[3])


def rotation_angle(error) -> float:
    """Return the angle (rad, [0, pi]) of a quaternion (x, y, z, w) with w >= 0."""
    x, y, z, w = error
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)


class RecoveryLaw:
    """The saturated quaternion P -> rate P law (see the module docstring)."""

    def __init__(self, settings, quad, rate_min, rate_max):
        self.attitude_p = settings['recovery.attitude_p'].tolist()
        self.rate_gain = settings['recovery.rate_gain'].tolist()
        self.inertia = quad.inertia.tolist()
        self.torque_min = settings['torque_min'].tolist()
        self.torque_max = settings['torque_max'].tolist()
        self.rate_min, self.rate_max = list(rate_min), list(rate_max)

    def rate_setpoint(self, attitude, reference, gain_cap=None) -> list:
        """
        Return omega_sp (rad/s, body FRD) towards the reference, within the rate bounds.

        ``gain_cap``: per axis, the attitude gain at most this (1/s; None: no cap).
        """
        vector = attitude_error(attitude, reference)[:3]
        gains = self.attitude_p if gain_cap is None else \
            [min(gain, cap) for gain, cap in zip(self.attitude_p, gain_cap)]
        setpoint = [2.0 * gain * value for gain, value in zip(gains, vector)]
        scale = 1.0  # keep the direction: the rotation stays about the error's axis
        for value, low, high in zip(setpoint, self.rate_min, self.rate_max):
            if value > high:
                scale = min(scale, high / value)
            elif value < low:
                scale = min(scale, low / value)
        return [scale * value for value in setpoint]

    def torque(self, rates, rate_sp) -> list:
        """Return the saturated rate-loop torques towards the rate setpoint, N*m."""
        return [min(max(inertia * gain * (sp - rate), low), high) for inertia, gain, sp, rate,
                low, high in zip(self.inertia, self.rate_gain, rate_sp, rates, self.torque_min,
                                 self.torque_max)]


class RecoverySupervisor:
    """
    A controller that is its inner controller inside its region and the recovery law outside.

    It has the inner controller's interface: ``step``, ``reset`` and every other attribute
    (``name``, ``failures``, ``seed``, ``set_timing``, ...) are the inner controller's.
    """

    _OWN = frozenset((
        'inner', 'law', 'ts', 'rates_out', 'entry_pitch', 'handback_pitch', 'entry_low',
        'entry_high', 'handback_low', 'handback_high', 'failure_streak', 'handback_error',
        'entry_error', 'dwell_steps', 'blend_steps', 'slew_step', 'lookahead', 'recovering',
        'entries', 'recovery_steps', 'streak', 'inside_steps', 'blend_left', 'last_output',
        '_seedable', 'handback_max_age', 'state_age_s'))

    def __init__(self, inner, settings, quad):
        set_own = object.__setattr__
        set_own(self, 'inner', inner)
        rates_out = hasattr(inner, 'set_timing')  # flmpc_rate: body-rate targets out
        set_own(self, 'rates_out', rates_out)
        rate_min, rate_max = settings['rate_min'], settings['rate_max']
        if rates_out:  # the bounds RateFLMPC clips its rate targets to
            rate_min, rate_max = inner._rate_lo, inner._rate_hi
        set_own(self, 'law', RecoveryLaw(settings, quad, rate_min.tolist(), rate_max.tolist()))
        ts = settings['ts']
        entry, handback = settings['recovery.rate_entry_factor'], \
            settings['recovery.rate_handback_factor']
        values = {
            'ts': ts,
            'entry_pitch': math.radians(settings['recovery.pitch_entry_deg']),
            'handback_pitch': math.radians(settings['recovery.pitch_handback_deg']),
            'entry_low': (entry * settings['rate_min']).tolist(),
            'entry_high': (entry * settings['rate_max']).tolist(),
            'handback_low': (handback * settings['rate_min']).tolist(),
            'handback_high': (handback * settings['rate_max']).tolist(),
            'failure_streak': settings['recovery.failure_streak'],
            'handback_error': settings['recovery.handback_attitude_error_rad'],
            'entry_error': settings['recovery.attitude_entry_rad'],
            'dwell_steps': max(1, int(math.ceil(settings['recovery.handback_dwell_s'] / ts
                                                - 1e-9))),
            'blend_steps': int(math.ceil(settings['recovery.handback_blend_s'] / ts - 1e-9)),
            'slew_step': settings['recovery.handback_torque_slew_nm_s'] * ts,
            'lookahead': settings['target_lookahead_s'],
            'handback_max_age': settings['recovery.handback_max_state_age_s'],
            'state_age_s': 0.0,  # no age reported: the state is taken as fresh
            '_seedable': hasattr(inner, 'seed') and not rates_out,
        }
        for name, value in values.items():
            set_own(self, name, value)
        self._clear()
        set_own(self, 'entries', 0)
        set_own(self, 'recovery_steps', 0)

    # ----- the inner controller's interface ---------------------------------------------

    def __getattr__(self, name):
        return getattr(object.__getattribute__(self, 'inner'), name)

    def __setattr__(self, name, value):
        if name in self._OWN:
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def __repr__(self):
        return f'RecoverySupervisor({self.inner!r})'

    def _clear(self):
        set_own = object.__setattr__
        set_own(self, 'recovering', False)
        set_own(self, 'streak', 0)
        set_own(self, 'inside_steps', 0)
        set_own(self, 'blend_left', 0)
        set_own(self, 'last_output', None)

    def reset(self):
        """
        Forget the inner controller's memory; the mode stays (and the counts).

        The mode is a judgement of the state, not memory: a node that resets its controller
        after a stale state mid-recovery must not hand a vehicle still in the hysteresis
        band to a law that cannot fly it.
        """
        self.inner.reset()
        recovering = self.recovering
        self._clear()
        self.recovering = recovering

    def note_state_age(self, age_s: float):
        """Tell how old the next step's state is (s): a late one defers a hand-back."""
        self.state_age_s = age_s

    @property
    def recovery_time_s(self) -> float:
        """Return the time spent in recovery since the controller was built (s)."""
        return self.recovery_steps * self.ts

    # ----- the step ---------------------------------------------------------------------

    def step(self, state, reference):
        """Return (torque, StepInfo) from the inner controller or, outside its region, recovery."""
        # plain floats: this check runs every step, beside a step of tens of microseconds
        try:
            values = state.tolist() if type(state) is np.ndarray else [float(v) for v in state]
            target = reference.tolist() if type(reference) is np.ndarray else \
                [float(v) for v in reference]
            phi, theta, psi, p, q, r = values
            roll_ref, pitch_ref, yaw_ref = target
            pitch = theta if -HALF_PI <= theta <= HALF_PI else \
                canonical_attitude(phi, theta, psi, False)[1]
        except (TypeError, ValueError):  # not 6 finite numbers: the inner controller says why
            return self.inner.step(state, reference)
        entered = False
        if not self.recovering:
            # NaN compares false: a non-finite state goes to the inner check, which refuses it
            low, high = self.entry_low, self.entry_high
            outside = (pitch > self.entry_pitch or pitch < -self.entry_pitch
                       or self.streak >= self.failure_streak
                       or p > high[0] or p < low[0] or q > high[1] or q < low[1]
                       or r > high[2] or r < low[2])
            if not outside:
                # the rotation is at most the sum of the Euler angles' differences (each a
                # rotation about one axis): below the threshold no quaternion is needed
                try:
                    bound = (abs(math.remainder(phi - roll_ref, TWO_PI))
                             + abs(math.remainder(theta - pitch_ref, TWO_PI))
                             + abs(math.remainder(psi - yaw_ref, TWO_PI)))
                except ValueError:  # an infinite angle: the inner controller refuses it
                    return self.inner.step(state, reference)
                outside = bound > self.entry_error and self.entry_error < rotation_angle(
                    attitude_error((phi, theta, psi), target))
            if not outside:
                return self._nominal(state, reference)
            self.recovering, self.inside_steps, entered = True, 0, True
            self.entries += 1
            reason = self._entry_reason(pitch, (p, q, r))
        else:
            reason = ''
        return self._recover(state, reference, entered, reason)

    def _entry_reason(self, pitch, rates) -> str:
        """Say which part of the entry region the state is in (for the entry's warning)."""
        if abs(pitch) > self.entry_pitch:
            return f'|pitch| {math.degrees(abs(pitch)):.1f} deg'
        if self.streak >= self.failure_streak:
            return f'{self.streak} QP fallbacks in a row'
        if self._beyond(rates, self.entry_low, self.entry_high):
            return f'body rates {", ".join(f"{rate:.2f}" for rate in rates)} rad/s'
        return 'rotation to the reference'

    @staticmethod
    def _beyond(rates, low, high) -> bool:
        return (rates[0] > high[0] or rates[0] < low[0] or rates[1] > high[1]
                or rates[1] < low[1] or rates[2] > high[2] or rates[2] < low[2])

    def _nominal(self, state, reference):
        blending = self.blend_left > 0
        if blending and self._seedable:  # as if the torque applied had been held till now
            self.inner.seed(state, self.last_output)
        torque, info = self.inner.step(state, reference)
        # a soft-bound solution is the law coping (rates brought back into their bounds as
        # fast as the torque allows); only steps with no solution at all count
        if info.no_solution:
            self.streak += 1
        elif self.streak:
            self.streak = 0
        if blending:
            self.blend_left -= 1
            torque = np.clip(torque, self.last_output - self.slew_step,
                             self.last_output + self.slew_step)
            self.last_output = torque
        info.mode = self.inner.name
        info.recovery_entries = self.entries
        info.recovery_time_s = self.recovery_steps * self.ts
        return torque, info

    def _recover(self, state, reference, entered, reason=''):
        start = time.perf_counter()
        x, ref = check_state_and_reference(state, reference)
        attitude = canonical_attitude(*x[0:3].tolist())
        rates = x[3:6].tolist()
        reference = ref.tolist()
        rate_sp = self.law.rate_setpoint(attitude, reference, self._gain_cap())
        torque = self.law.torque(rates, rate_sp)
        self.recovery_steps += 1
        # a late state restarts the dwell: the nominal law takes over only on a fresh stream
        inside = (self.state_age_s <= self.handback_max_age
                  and abs(attitude[1]) < self.handback_pitch
                  and not self._beyond(rates, self.handback_low, self.handback_high)
                  and rotation_angle(attitude_error(attitude, reference)) < self.handback_error)
        self.inside_steps = self.inside_steps + 1 if inside else 0
        if entered:  # no memory across recovery: the inner controller starts anew after it
            self.inner.reset()
        if self.inside_steps >= self.dwell_steps:
            self._hand_back(rate_sp, torque)
        info = StepInfo(status=f'{RECOVERY}: entered on {reason}' if entered else RECOVERY,
                        mode=RECOVERY, recovery_entries=self.entries,
                        recovery_time_s=self.recovery_steps * self.ts, entered_recovery=entered)
        if self.rates_out:
            info.predicted_rates = np.array(rate_sp)
            info.predicted_attitude = self._attitude_ahead(attitude, rate_sp)
        else:
            info.predicted_rates = np.array(rate_sp)
            info.predicted_attitude = np.array(attitude)
        info.step_time_s = time.perf_counter() - start
        return np.array(torque), info

    def _gain_cap(self):
        """
        Return the attitude gains' cap behind an autopilot's rate loop (None for torque out).

        flmpc_rate keeps its outer loop slower than the rate loop it models: its reference
        trajectory's time per axis (``reference_time``, from the loop's 63 % time and its
        uncertainty). The recovery law's attitude gain is held to its inverse too, for an
        attitude gain faster than a slow rate loop (PX4's yaw) rings on it
        (docs/controller.md#recovery).
        """
        if not self.rates_out:
            return None
        return [1.0 / t if t > 0.0 else math.inf for t in self.inner.reference_time.tolist()]

    def _hand_back(self, rate_sp, torque):
        """Leave recovery: the next step is the inner controller's, from this step's output."""
        self.recovering, self.streak, self.inside_steps = False, 0, 0
        self.inner.reset()
        if self.rates_out:  # hold the last rate target: RateFLMPC plans its increments
            self.inner.prev_command = np.array(rate_sp)
            return
        self.last_output = np.array(torque)
        self.blend_left = max(1, self.blend_steps)  # at least the seeded hand-back step

    def _attitude_ahead(self, attitude, rate_sp) -> np.ndarray:
        """Return the attitude the rate target leads to ``target_lookahead_s`` ahead."""
        q = euler_quaternion(*attitude)
        rx, ry, rz = (self.lookahead * value for value in rate_sp)
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        if angle > 0.0:  # q times the turn about the body axis
            s = math.sin(0.5 * angle) / angle
            q = quaternion_product(q, (s * rx, s * ry, s * rz, math.cos(0.5 * angle)))
        return np.array(quaternion_to_euler(q))
