"""
The installed package has the layout ``ros2 run``, launch_ros and the ament index expect.

Checked twice: in the prefix scripts/env.sh installs into ($VIRTUAL_ENV, which is
AMENT_PREFIX_PATH), and in a fresh ``colcon build`` of a copy of the tree, as a ROS 2
workspace would build it.
"""

import os
from pathlib import Path
import py_compile
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.integration

PACKAGE = 'flmpc_ros'
ROOT = Path(__file__).resolve().parents[2]
# executable -> the ROS_DOMAIN_ID its test uses (none of them talks DDS for --help)
EXECUTABLES = {'controller': 154, 'sim_node': 155, 'reference': 156, 'flmpc-reproduce': 157,
               'flmpc-closed-loop': 149, 'mavlink_bridge': 158, 'px4_dds_bridge': 159,
               'recorder': 160}
NOT_COPIED = ('.venv', '.git', 'build', 'install', 'log', 'out', '*.egg-info', '__pycache__',
              '.pytest_cache')


def _environment(domain_id: int, **extra) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **extra)
    env.pop('ROS_STATIC_PEERS', None)
    return env


@pytest.fixture(name='prefix', scope='module')
def prefix_fixture() -> Path:
    """Return the install prefix of the package, as the ament index resolves it."""
    packages = pytest.importorskip('ament_index_python.packages')
    try:
        return Path(packages.get_package_prefix(PACKAGE))
    except packages.PackageNotFoundError:
        pytest.skip(f'{PACKAGE} is not in AMENT_PREFIX_PATH (run `source scripts/env.sh`)')


def test_ament_index_resolves_the_package(prefix):
    from ament_index_python.packages import get_package_share_directory
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()
    assert Path(get_package_share_directory(PACKAGE)) == prefix / 'share' / PACKAGE


@pytest.fixture(name='help_runs', scope='module')
def help_runs_fixture(prefix):
    """Start every executable's ``--help`` at once (each only reads), then collect them."""
    runs = {}
    for exe, domain_id in EXECUTABLES.items():
        path = prefix / 'lib' / PACKAGE / exe
        if path.is_file() and os.access(path, os.X_OK):
            runs[exe] = subprocess.Popen(
                [str(path), '--help'], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True, env=_environment(domain_id), stdin=subprocess.DEVNULL)
    done = {}
    try:
        for exe, proc in runs.items():
            stdout, stderr = proc.communicate(timeout=120)
            done[exe] = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
    finally:
        for proc in runs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return done


@pytest.mark.parametrize('exe', sorted(EXECUTABLES))
def test_executable_is_installed_and_answers_help(prefix, help_runs, exe):
    path = prefix / 'lib' / PACKAGE / exe
    assert path.is_file(), f'{path} missing'
    assert os.access(path, os.X_OK), f'{path} is not executable'
    done = help_runs[exe]
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.strip(), f'{exe} --help printed nothing'


def test_share_holds_package_xml_config_and_launch(prefix):
    share = prefix / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    for name in ('flmpc.yaml', 'quadrotor.yaml', 'scenarios/case1.yaml',
                 'scenarios/case2.yaml', 'scenarios/case3.yaml'):
        assert (share / 'config' / name).is_file(), name
    launch_file = share / 'launch' / 'closed_loop.launch.py'
    assert launch_file.is_file()
    # ros2 launch is not on PyPI; compiling is what can be checked here.
    py_compile.compile(str(launch_file), doraise=True)


def test_launch_description_builds():
    pytest.importorskip('launch_ros', reason='launch_ros is not installed (not on PyPI); '
                                             'the launch file is only compiled')
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        'closed_loop_launch', ROOT / 'launch' / 'closed_loop.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.generate_launch_description().entities


def test_colcon_build_installs_the_ros_layout(tmp_path):
    """Build a copy of the tree with colcon (colcon-core, colcon-ros, python-setup-py)."""
    colcon = shutil.which('colcon')
    if colcon is None:
        pytest.skip('colcon is not installed')
    source = tmp_path / 'src' / PACKAGE
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(*NOT_COPIED))
    done = subprocess.run(
        [colcon, '--log-base', str(tmp_path / 'log'), 'build',
         '--base-paths', str(tmp_path / 'src'), '--build-base', str(tmp_path / 'build'),
         '--install-base', str(tmp_path / 'install')],
        capture_output=True, text=True, timeout=300, cwd=tmp_path, stdin=subprocess.DEVNULL,
        env=_environment(158, COLCON_HOME=str(tmp_path / 'colcon_home')))
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    install = tmp_path / 'install' / PACKAGE
    controller = install / 'lib' / PACKAGE / 'controller'
    assert controller.is_file() and os.access(controller, os.X_OK)
    assert (install / 'share' / PACKAGE / 'package.xml').is_file()
    assert (install / 'share' / PACKAGE / 'launch' / 'closed_loop.launch.py').is_file()
    # The colcon-built script runs from the colcon install, not from the venv's copy.
    site = next(install.glob('lib/python*/site-packages'))
    env = _environment(158, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(install))
    check = subprocess.run(
        [sys.executable, '-c', 'import sim_node.reference as m; print(m.__file__)'],
        capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert check.returncode == 0 and str(site) in check.stdout, check.stdout + check.stderr
    done = subprocess.run([str(install / 'lib' / PACKAGE / 'sim_node'), '--help'],
                          capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
