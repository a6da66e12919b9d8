"""Shared pytest setup: keep ROS traffic on this machine, plots headless."""

import os
from pathlib import Path
import sys

# Set before any test module imports rclpy or matplotlib.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', '77')
os.environ.setdefault('MPLBACKEND', 'Agg')

# The test helpers (test/integration/support) import as ``support.*`` from every test.
_INTEGRATION = str(Path(__file__).resolve().parent / 'integration')
if _INTEGRATION not in sys.path:
    sys.path.insert(0, _INTEGRATION)


from support import preloaded  # noqa: E402 - needs the path above

# The integration tests' node processes fork from a preloaded Python (support/preloaded.py)
preloaded.install()


def pytest_collection_modifyitems(config, items):
    # Everything under test/integration starts real processes: mark it whatever its
    # module says, so that `-m "not integration"` is the unit tier and nothing more.
    integration = Path(_INTEGRATION)
    for item in items:
        if integration in Path(str(item.fspath)).parents:
            item.add_marker('integration')


def pytest_configure(config):
    # Also declared in pytest.ini; repeated here so the markers exist when
    # pytest runs from another rootdir (e.g. colcon test on the package).
    config.addinivalue_line('markers', 'integration: starts real processes (ROS nodes)')
    config.addinivalue_line('markers', 'slow: takes more than a few seconds')
    config.addinivalue_line('markers', 'lint: ament_flake8 / ament_pep257 style checks')
    config.addinivalue_line('markers', 'serial: real-time; run alone after the parallel phase')
