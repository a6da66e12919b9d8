"""Attitude controllers behind one interface: FLMPC, LMPC, AMPC and a cascaded baseline."""

from flmpc_ros.core.compiled import COMPILED
from flmpc_ros.core.config import load_controller_settings, Settings
from flmpc_ros.core.controllers.autopilot import RateFLMPC
from flmpc_ros.core.controllers.base import AttitudeController, StepInfo
from flmpc_ros.core.controllers.cascaded import CascadedController
from flmpc_ros.core.controllers.mpc import AMPC, FLMPC, LMPC
from flmpc_ros.core.controllers.recovery import RecoverySupervisor
import numpy as np

_REGISTRY = {'flmpc': FLMPC, 'lmpc': LMPC, 'ampc': AMPC, 'cascaded': CascadedController,
             'flmpc_rate': RateFLMPC}
# the settings that choose which kernels a step calls, and with which array layouts
_CODE_PATH_SETTINGS = ('constraint_mode', 'mn_along_horizon', 'rate_constraint', 'solver')
_warmed_up = set()


def make_controller(name: str, settings, quad) -> AttitudeController:
    """
    Build the controller called ``name`` (flmpc, lmpc, ampc, cascaded or flmpc_rate).

    With ``recovery.enabled`` it comes inside a ``RecoverySupervisor`` (controllers/recovery.py),
    which has the same interface and is the controller itself inside its region.
    """
    try:
        cls = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown controller {name!r}; expected one of {sorted(_REGISTRY)}') \
            from None
    if not isinstance(settings, Settings):
        settings = load_controller_settings(overrides=dict(settings or {}))
    code_path = (name,) + tuple(settings[key] for key in _CODE_PATH_SETTINGS)
    if COMPILED and code_path not in _warmed_up:  # once per process and code path
        _warm_up(cls(settings, quad))
        _warmed_up.add(code_path)
    controller = cls(settings, quad)
    if settings['recovery.enabled']:
        return RecoverySupervisor(controller, settings, quad)
    return controller


def _warm_up(controller: AttitudeController):
    """
    Step a throw-away controller twice, compiling its kernels now.

    numba compiles them (or loads them from its cache) at the first call; this
    moves that cost to start-up, out of the first control period.
    """
    hover, tilted = np.zeros(6), np.array([0.1, -0.1, 0.2, 0.3, -0.2, 0.1])
    controller.step(hover, np.zeros(3))
    controller.step(tilted, np.array([0.2, 0.1, -0.3]))
    relaxed = getattr(controller, 'relaxed', None)  # the infeasible-QP fallback's twin
    if relaxed is not None:
        _warm_up(relaxed)


__all__ = ['AttitudeController', 'RecoverySupervisor', 'StepInfo', 'make_controller']
