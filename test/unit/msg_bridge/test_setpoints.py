"""The bridges' shared core (``msg_bridge.setpoints``) loads no MAVLink, and PX4's bridge none."""

import os
from pathlib import Path
import subprocess
import sys

from msg_bridge import setpoints
import pytest

ROOT = Path(__file__).resolve().parents[3]


def _import_with_pymavlink_blocked(module: str) -> subprocess.CompletedProcess:
    # a fresh interpreter: this one may have loaded pymavlink for other tests already
    code = ('import sys\n'
            "sys.modules['pymavlink'] = None\n"   # any import of it now raises ImportError
            f'import {module}\n'
            "loaded = sorted(m for m in sys.modules if m.startswith('msg_bridge.'))\n"
            'print(" ".join(loaded))\n')
    env = {**os.environ, 'PYTHONPATH': str(ROOT)}
    return subprocess.run([sys.executable, '-c', code], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.integration  # a fresh interpreter: a process of its own
@pytest.mark.parametrize('module', ['msg_bridge.setpoints', 'msg_bridge.px4_dds_bridge'])
def test_imports_with_pymavlink_blocked(module):
    if module.endswith('px4_dds_bridge'):
        pytest.importorskip('px4_msgs.msg')
    result = _import_with_pymavlink_blocked(module)
    assert result.returncode == 0, result.stderr
    loaded = set(result.stdout.split())
    assert module in loaded
    assert not loaded & {'msg_bridge.link', 'msg_bridge.encode', 'msg_bridge.bridge'}


def test_px4_output_modes_are_the_schema_choices_each_with_its_own_flag():
    bridge = pytest.importorskip('msg_bridge.px4_dds_bridge')
    from flmpc_ros.ros.choices import PX4_DDS_MODES
    assert tuple(bridge.OUTPUTS) == PX4_DDS_MODES
    for mode, output in bridge.OUTPUTS.items():
        assert [name for name, on in output.offboard_flags.items() if on] == [mode]
        cache = bridge.px4_setpoints(bridge.Settings(
            bridge.PX4_DDS_SCHEMA, {**bridge.shipped_defaults(), 'mode': mode}))
        assert cache.needed[0] == output.setpoint


def test_the_cache_checks_only_what_the_stream_needs_in_order():
    cache = setpoints.SetpointCache(('torque',), 0.5, setpoints.ThrustInput(True, 0.5))
    assert cache.needed == ('torque', 'thrust')
    assert cache.stale_reason(0.0) == 'torque setpoint stale'
    cache.torque = setpoints.Stamped(None, 1.0)
    assert cache.stale_reason(1.25) == 'thrust stale'
    cache.thrust = setpoints.Stamped(0.75, 1.125)
    assert cache.stale_reason(1.25) == '' and cache.age(1.25) == 0.25
    assert cache.thrust_command() == (0.75, False)
    assert cache.stale_reason(1.625) == 'torque setpoint stale'
    with pytest.raises(ValueError, match='unknown setpoints'):
        setpoints.SetpointCache(('position',), 0.5, setpoints.ThrustInput(False, 0.5))


def test_thrust_is_scaled_then_clamped_and_a_non_finite_one_refused():
    assert setpoints.scale_thrust(0.5, 3.0) == (1.0, True)
    assert setpoints.scale_thrust(-0.25, 1.0) == (0.0, True)
    with pytest.raises(ValueError, match='not finite'):
        setpoints.scale_thrust(float('inf'), 1.0)
