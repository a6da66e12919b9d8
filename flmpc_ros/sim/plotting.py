"""
Figures in the manner of the paper's Figures 3-6, one PNG per scenario.

Rows: (a) attitude angles against their reference, (b) body rates with the rate
bounds dashed, (c) torques with the torque bounds dashed, one column per axis, and
(d) the wall time of every control step per controller, in ms. All controllers of a
scenario are overlaid. Uses matplotlib's Agg canvas directly (no pyplot state), so
it works headless and leaves no global figure state behind.
"""

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np

AXIS_NAMES = ('roll', 'pitch', 'yaw')
ANGLE_LABELS = (r'$\phi$ (rad)', r'$\theta$ (rad)', r'$\psi$ (rad)')
RATE_LABELS = ('p (rad/s)', 'q (rad/s)', 'r (rad/s)')
TORQUE_LABELS = (r'$U_1$ (N m)', r'$U_2$ (N m)', r'$U_3$ (N m)')
BOUND_STYLE = {'color': 'k', 'linestyle': '--', 'linewidth': 0.8}


def plot_scenario(scenario, traces, torque_max, rate_max, path) -> Path:
    """Write the figure of one scenario; ``traces`` maps controller name -> Trace."""
    if not traces:
        raise ValueError(f'{scenario.name}: no traces to plot')
    figure = Figure(figsize=(13, 12), layout='constrained')
    FigureCanvasAgg(figure)
    grid = figure.add_gridspec(4, 3)
    _plot_rows(figure, grid, traces, np.asarray(torque_max), np.asarray(rate_max))
    _plot_step_times(figure.add_subplot(grid[3, :]), traces)
    figure.suptitle(f'{scenario.name}: {scenario.description}', fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    return path


def _plot_rows(figure, grid, traces, torque_max, rate_max):
    first = next(iter(traces.values()))
    for axis in range(3):
        angle = figure.add_subplot(grid[0, axis])
        rate = figure.add_subplot(grid[1, axis], sharex=angle)
        torque = figure.add_subplot(grid[2, axis], sharex=angle)
        angle.plot(first.t, first.reference[:, axis], color='k', linestyle=':',
                   linewidth=1.2, label='reference')
        for name, trace in traces.items():
            angle.plot(trace.t, trace.state[:, axis], linewidth=1.0, label=name)
            rate.plot(trace.t, trace.state[:, 3 + axis], linewidth=1.0, label=name)
            torque.plot(trace.t, trace.torque[:, axis], linewidth=1.0, label=name)
        _bounds(rate, rate_max[axis])
        _bounds(torque, torque_max[axis])
        _label(angle, ANGLE_LABELS[axis], f'(a) {AXIS_NAMES[axis]} angle')
        _label(rate, RATE_LABELS[axis], f'(b) {AXIS_NAMES[axis]} body rate')
        _label(torque, TORQUE_LABELS[axis], f'(c) {AXIS_NAMES[axis]} torque')
        torque.set_xlabel('t (s)')
        if axis == 0:
            angle.legend(fontsize=8, loc='best')


def _plot_step_times(axes, traces):
    for name, trace in traces.items():
        axes.plot(trace.t_control, 1e3 * trace.step_time_s, linewidth=0.8,
                  label=f'{name} (mean {1e3 * np.mean(trace.step_time_s):.2f} ms)')
    # Log scale: the controllers' times differ by orders of magnitude.
    axes.set_yscale('log')
    _label(axes, 'step time (ms)', '(d) computation time per control step')
    axes.set_xlabel('t (s)')
    axes.legend(fontsize=8, loc='upper right')


def _bounds(axes, bound):
    axes.axhline(bound, **BOUND_STYLE)
    axes.axhline(-bound, **BOUND_STYLE)


def _label(axes, ylabel, title):
    axes.set_ylabel(ylabel)
    axes.set_title(title, fontsize=9)
    axes.grid(True, linewidth=0.3)
