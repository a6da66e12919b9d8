"""
Closed-loop runs: one controller against the nonlinear plant, as a scenario says.

Timing of a run (``run_closed_loop``):

- the plant (``QuadrotorPlant`` with ``plant_params.replace(**scenario.plant_overrides)``)
  advances one RK4 step per plant period ``1 / plant_rate_hz``; the plant rate must be
  at least 1 kHz and a whole multiple of the control rate ``1 / Ts``;
- every Ts the controller sees the measurement (true state plus the scenario's
  measurement noise, drawn once per control step) and the reference at that instant;
- its torque is held over the whole Ts (zero-order hold); a fresh disturbance torque
  is drawn every plant step and added to it before the plant sees it;
- each ``controller.step`` call is timed with ``time.perf_counter``;
- the scenario's ``plant_changes`` (a payload) take effect at the first control step at
  or after their time: the plant goes on from its state with the new inertia.

The controller is ``reset()`` (and its model-error estimate, if it has one, returned to
the nominal model) before the run, so a run never depends on a previous one.
"""

from dataclasses import dataclass, fields
import math
import time

from flmpc_ros.core.model import QuadrotorPlant
import numpy as np

MIN_PLANT_RATE_HZ = 1000.0


@dataclass
class Trace:
    """
    Everything a run recorded, as numpy arrays.

    Plant rate (N + 1 samples, t = 0 ... duration): ``t`` (s), ``reference`` (N+1, 3) rad,
    ``state`` (N+1, 6) the TRUE plant state, ``torque`` (N+1, 3) N*m the held controller
    output (without disturbance) applied from that sample on, ``disturbance`` (N+1, 3) N*m
    added to it. No plant step follows the last sample, so its torque and disturbance
    repeat the previous sample's.

    Control rate (K samples, t = 0 ... duration - Ts): ``t_control``, ``reference_control``
    (K, 3), ``measured`` (K, 6) what the controller saw, ``torque_command`` (K, 3),
    ``step_time_s`` (wall time of each ``step`` call), ``qp_time_s`` (the controller's
    own QP time), ``iterations``, ``status`` (text), ``fallback`` and ``guard_active``
    (bool), ``cost``, ``plant_inertia`` (K, 3) the plant's true inertia, ``estimated_inertia``
    (K, 3) the controller's estimate after the step (its nominal model without an
    estimator). ``failures`` is how many fallbacks the controller counted in the run.
    """

    scenario: str
    controller: str
    ts: float
    plant_rate_hz: float
    t: np.ndarray
    reference: np.ndarray
    state: np.ndarray
    torque: np.ndarray
    disturbance: np.ndarray
    t_control: np.ndarray
    reference_control: np.ndarray
    measured: np.ndarray
    torque_command: np.ndarray
    step_time_s: np.ndarray
    qp_time_s: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    guard_active: np.ndarray
    cost: np.ndarray
    failures: int = 0
    plant_inertia: np.ndarray = None
    estimated_inertia: np.ndarray = None

    def array_fields(self):
        """Return the names of the fields that hold arrays."""
        return [f.name for f in fields(self) if isinstance(getattr(self, f.name), np.ndarray)]


def plant_steps_per_control_step(plant_rate_hz: float, ts: float) -> int:
    """Return plant steps per Ts; ValueError unless >= 1 kHz and a whole multiple."""
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'control period ts must be a finite number > 0 s, got {ts!r}')
    if not (math.isfinite(plant_rate_hz) and plant_rate_hz >= MIN_PLANT_RATE_HZ):
        raise ValueError(f'plant_rate_hz must be >= {MIN_PLANT_RATE_HZ:g} Hz, '
                         f'got {plant_rate_hz!r}')
    ratio = plant_rate_hz * ts
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * ratio:
        raise ValueError(f'plant_rate_hz={plant_rate_hz:g} Hz gives {ratio:g} plant steps per '
                         f'Ts={ts:g} s; it must be a whole number')
    return int(steps)


def control_step_count(duration_s: float, ts: float) -> int:
    """Return the number of control steps that cover the duration."""
    # The tolerance keeps 5.0 / 0.01 = 500.0000000001 from adding a step.
    return max(1, int(math.ceil(duration_s / ts - 1e-9)))


def run_closed_loop(scenario, controller, plant_params, ts: float) -> Trace:
    """Run ``controller`` against the plant for ``scenario``; see the module docstring."""
    steps_per_ts = plant_steps_per_control_step(scenario.plant_rate_hz, ts)
    n_control = control_step_count(scenario.duration_s, ts)
    dt = ts / steps_per_ts
    schedule = scenario.plant_schedule(plant_params)
    plant = QuadrotorPlant(schedule.params, x0=scenario.initial_state, max_substep=dt)
    recorder = _Recorder(scenario, ts, steps_per_ts, n_control)
    noise = scenario.make_noise()
    disturbance = scenario.make_disturbance()
    controller.reset()
    estimator = getattr(controller, 'estimator', None)
    if estimator is not None:
        controller.reset_estimator()
    failures_before = controller.failures
    name = getattr(controller, 'name', type(controller).__name__)
    recorder.state[0] = plant.state
    for k in range(n_control):
        changed = schedule.due(k * ts)
        if changed is not None:  # a payload: the same motion goes on with the new inertia
            plant = QuadrotorPlant(changed, x0=plant.state, max_substep=dt)
        recorder.plant_inertia[k] = plant.params.inertia
        try:
            torque = _control_step(k, recorder, controller, noise)
            recorder.estimated_inertia[k] = plant_params.inertia if estimator is None \
                else estimator.inertia
            _hold_torque(k, recorder, plant, torque, disturbance, dt)
        except ValueError as error:
            raise ValueError(f'{scenario.name} / {name}: at t={k * ts:.3f} s: {error}') \
                from error
    return recorder.trace(scenario.name, name, controller.failures - failures_before)


def _control_step(k, recorder, controller, noise) -> np.ndarray:
    x_true = recorder.state[k * recorder.steps_per_ts]
    measured = noise.apply(x_true) if noise.active else x_true.copy()
    start = time.perf_counter()
    torque, info = controller.step(measured, recorder.reference_control[k])
    recorder.step_time_s[k] = time.perf_counter() - start
    torque = np.array(torque, dtype=float).reshape(-1)
    recorder.record_control(k, measured, torque, info)
    return torque


def _hold_torque(k, recorder, plant, torque, disturbance, dt):
    first, count = k * recorder.steps_per_ts, recorder.steps_per_ts
    if not disturbance.active:  # the torque is constant over Ts: one call for all steps
        recorder.state[first + 1:first + 1 + count] = plant.step_many(torque, dt, count)
        recorder.torque[first:first + count] = torque
        return
    for i in range(first, first + count):
        push = disturbance.sample() if disturbance.active else recorder.no_disturbance
        recorder.state[i + 1] = plant.step(torque + push, dt)
        recorder.torque[i] = torque
        recorder.disturbance[i] = push


class _Recorder:
    """Preallocated arrays for one run, so the loop creates no per-step objects."""

    def __init__(self, scenario, ts, steps_per_ts, n_control):
        n_plant = n_control * steps_per_ts
        self.ts = ts
        self.plant_rate_hz = scenario.plant_rate_hz
        self.steps_per_ts = steps_per_ts
        # Times from indices, not by summing dt, so they carry no rounding drift.
        self.t = np.arange(n_plant + 1) * (ts / steps_per_ts)
        self.t_control = np.arange(n_control) * ts
        self.reference = scenario.reference_at(self.t)
        self.reference_control = scenario.reference_at(self.t_control)
        self.state = np.zeros((n_plant + 1, 6))
        self.torque = np.zeros((n_plant + 1, 3))
        self.disturbance = np.zeros((n_plant + 1, 3))
        self.no_disturbance = np.zeros(3)
        self.measured = np.zeros((n_control, 6))
        self.torque_command = np.zeros((n_control, 3))
        self.step_time_s = np.zeros(n_control)
        self.qp_time_s = np.zeros(n_control)
        self.iterations = np.zeros(n_control, dtype=int)
        self.status = [''] * n_control
        self.fallback = np.zeros(n_control, dtype=bool)
        self.guard_active = np.zeros(n_control, dtype=bool)
        self.cost = np.zeros(n_control)
        self.plant_inertia = np.zeros((n_control, 3))
        self.estimated_inertia = np.zeros((n_control, 3))

    def record_control(self, k, measured, torque, info):
        """Store what control step k saw and returned."""
        self.measured[k] = measured
        self.torque_command[k] = torque
        self.qp_time_s[k] = info.qp_time_s
        self.iterations[k] = info.iterations
        self.status[k] = info.status
        self.fallback[k] = info.fallback_used
        self.guard_active[k] = info.guard_active
        self.cost[k] = info.cost

    def trace(self, scenario_name, controller_name, failures) -> Trace:
        """Return the finished Trace; the last plant sample repeats the one before."""
        self.torque[-1] = self.torque[-2]
        self.disturbance[-1] = self.disturbance[-2]
        return Trace(
            scenario=scenario_name, controller=controller_name, ts=self.ts,
            plant_rate_hz=self.plant_rate_hz, t=self.t, reference=self.reference,
            state=self.state, torque=self.torque, disturbance=self.disturbance,
            t_control=self.t_control, reference_control=self.reference_control,
            measured=self.measured, torque_command=self.torque_command,
            step_time_s=self.step_time_s, qp_time_s=self.qp_time_s,
            iterations=self.iterations, status=np.array(self.status, dtype=object),
            fallback=self.fallback, guard_active=self.guard_active, cost=self.cost,
            failures=int(failures), plant_inertia=self.plant_inertia,
            estimated_inertia=self.estimated_inertia)
