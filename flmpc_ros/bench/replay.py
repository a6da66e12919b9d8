"""
The benchmarked controllers and the states they are timed on.

``VARIANTS`` are the package's controllers with the settings each row of
``flmpc-bench`` uses; ``PEERS`` the NMPC peers (``flmpc_ros.bench.peers``). Every mode
of the bench (``cli``, ``parts``, ``bounds``) builds them here and replays the states
of one closed-loop FLMPC run (``recorded_states``), so that each is timed on the same
inputs.
"""

from flmpc_ros.core.controllers import make_controller
from flmpc_ros.sim.simulation import run_closed_loop

VARIANTS = {  # name: (controller type, setting overrides); the default solver is DAQP
    'flmpc_exact': ('flmpc', {'constraint_mode': 'exact'}),
    'flmpc_paper': ('flmpc', {'constraint_mode': 'paper'}),
    'flmpc_held': ('flmpc', {'constraint_mode': 'exact', 'mn_along_horizon': False}),
    'flmpc_exact_osqp': ('flmpc', {'constraint_mode': 'exact', 'solver': 'osqp'}),
    'flmpc_paper_osqp': ('flmpc', {'constraint_mode': 'paper', 'solver': 'osqp'}),
    'lmpc': ('lmpc', {}),
    'ampc': ('ampc', {}),
    'ampc_osqp': ('ampc', {'solver': 'osqp'}),
    'cascaded': ('cascaded', {}),
}
PEERS = ('dompc', 'casadi')


def build(name, settings, quad):
    """Build a benchmarked controller: a package variant or an NMPC peer."""
    if name in PEERS:
        from flmpc_ros.bench.peers import make_peer
        return make_peer(name, settings, quad)
    kind, overrides = VARIANTS[name]
    return make_controller(kind, settings.updated({'controller_type': kind, **overrides}), quad)


def recorded_states(scenario, settings, quad):
    """Return the (state, reference) pairs a closed-loop FLMPC run sees at each Ts."""
    trace = run_closed_loop(scenario, build('flmpc_exact', settings, quad), quad, settings['ts'])
    return trace.measured, trace.reference_control
