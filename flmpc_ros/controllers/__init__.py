"""Attitude controllers behind one interface: FLMPC, LMPC, AMPC and a cascaded baseline."""

from .base import AttitudeController, StepInfo
from .cascaded import CascadedController
from .mpc import AMPC, FLMPC, LMPC
from ..config import load_controller_settings, Settings

_REGISTRY = {'flmpc': FLMPC, 'lmpc': LMPC, 'ampc': AMPC, 'cascaded': CascadedController}


def make_controller(name: str, settings, quad) -> AttitudeController:
    """Build the controller called ``name`` ('flmpc', 'lmpc', 'ampc' or 'cascaded')."""
    try:
        cls = _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f'unknown controller {name!r}; expected one of {sorted(_REGISTRY)}') \
            from None
    if not isinstance(settings, Settings):
        settings = load_controller_settings(overrides=dict(settings or {}))
    return cls(settings, quad)


__all__ = ['AttitudeController', 'StepInfo', 'make_controller']
