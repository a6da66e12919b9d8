"""The ament_python packaging files agree with each other and with the tree."""

import ast
import configparser
import glob
import os
import xml.etree.ElementTree as ET

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

EXEC_DEPENDS = [
    'rclpy', 'geometry_msgs', 'sensor_msgs', 'std_msgs', 'diagnostic_msgs',
    'std_srvs', 'rosgraph_msgs', 'ament_index_python',
    'python3-numpy', 'python3-scipy', 'python3-osqp-pip', 'python3-pymavlink-pip',
    'python3-yaml', 'python3-matplotlib',
]
TEST_DEPENDS = ['ament_flake8', 'ament_pep257', 'python3-pytest']


def _path(*parts):
    return os.path.join(ROOT, *parts)


def _package_xml():
    return ET.parse(_path('package.xml')).getroot()


def _setup_py_globs():
    """Return every string pattern passed to glob() in setup.py."""
    with open(_path('setup.py'), encoding='utf-8') as f:
        tree = ast.parse(f.read())
    patterns = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id == 'glob' and node.args
                and isinstance(node.args[0], ast.Constant)):
            patterns.append(node.args[0].value)
    return patterns


def test_package_xml_is_format_3_ament_python():
    root = _package_xml()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'flmpc_ros'
    assert root.findtext('version') == '0.1.0'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.findtext('export/build_type') == 'ament_python'


def test_package_xml_declares_dependencies():
    root = _package_xml()
    exec_depends = [e.text for e in root.findall('exec_depend')]
    test_depends = [e.text for e in root.findall('test_depend')]
    assert sorted(set(EXEC_DEPENDS) - set(exec_depends)) == []
    assert sorted(set(TEST_DEPENDS) - set(test_depends)) == []
    assert len(exec_depends) == len(set(exec_depends)), 'duplicate exec_depend'


def test_setup_cfg_installs_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser(interpolation=None)
    cfg.read(_path('setup.cfg'))
    assert cfg.get('install', 'install_scripts') == '$base/lib/flmpc_ros'
    assert cfg.get('develop', 'script_dir') == '$base/lib/flmpc_ros'


def test_ament_resource_marker_and_python_packages_exist():
    assert os.path.isfile(_path('resource', 'flmpc_ros'))
    for pkg in ('flmpc_ros', 'sim_node', 'msg_bridge'):
        assert os.path.isfile(_path(pkg, '__init__.py')), pkg


def test_every_config_yaml_is_installed_by_setup_py():
    patterns = _setup_py_globs()
    assert 'config/*.yaml' in patterns
    installed = set()
    for pattern in patterns:
        installed.update(os.path.relpath(p, ROOT) for p in glob.glob(_path(pattern)))
    present = {os.path.relpath(p, ROOT)
               for p in glob.glob(_path('config', '**', '*.yaml'), recursive=True)}
    assert present, 'no config/*.yaml found'
    assert sorted(present - installed) == []


def test_installed_share_layout_matches_tree():
    """After scripts/env.sh, ament_index_python finds the installed package."""
    ament_index_python = pytest.importorskip('ament_index_python.packages')
    try:
        share = ament_index_python.get_package_share_directory('flmpc_ros')
    except ament_index_python.PackageNotFoundError:
        pytest.skip('flmpc_ros is not installed in AMENT_PREFIX_PATH '
                    '(run through scripts/test.sh)')
    assert os.path.isfile(os.path.join(share, 'package.xml'))
    for path in glob.glob(_path('config', '**', '*.yaml'), recursive=True):
        rel = os.path.relpath(path, ROOT)
        assert os.path.isfile(os.path.join(share, rel)), rel


def _modules_of(subpackage: str):
    folder = _path('flmpc_ros', subpackage)
    names = []
    for path in sorted(glob.glob(os.path.join(folder, '**', '*.py'), recursive=True)):
        rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, '.')
        names.append(rel.removesuffix('.__init__'))
    return names


ROS_ONLY_MODULES = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'std_msgs',
                    'geometry_msgs', 'sensor_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
                    'std_srvs', 'launch', 'launch_ros', 'ament_index_python')


def test_core_and_sim_import_without_ros():
    """
    Import every module of flmpc_ros.core and flmpc_ros.sim with ROS blocked.

    A fresh interpreter, with a meta-path finder that refuses rclpy, the message
    packages, launch and the ament index, imports each module; one that reaches for
    ROS fails with ImportError naming it.
    """
    modules = _modules_of('core') + _modules_of('sim')
    assert 'flmpc_ros.core.controllers.mpc' in modules and 'flmpc_ros.sim.scenario' in modules
    script = f"""
import importlib, importlib.abc, sys
BLOCKED = {ROS_ONLY_MODULES!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BLOCKED:
            raise ImportError(f'ROS module {{name}} imported')
        return None
sys.meta_path.insert(0, Block())
for name in {modules!r}:
    importlib.import_module(name)
leaked = sorted(m for m in sys.modules if m.split('.')[0] in BLOCKED)
assert not leaked, leaked
print('imported', len({modules!r}))
"""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, '-c', script], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, MPLBACKEND='Agg'))
    assert done.returncode == 0, done.stdout + done.stderr
    assert f'imported {len(modules)}' in done.stdout


def test_the_ros_side_is_what_imports_ros():
    """The blocking check above has teeth: the controller node does import rclpy."""
    import subprocess
    import sys
    script = ('import sys; import flmpc_ros.ros.controller_node; '
              "print('rclpy' in sys.modules)")
    done = subprocess.run([sys.executable, '-c', script], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == 'True'
