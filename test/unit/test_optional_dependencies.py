"""package.xml: px4_msgs and mavros_msgs are optional (REP 149 conditions), off by default."""

from pathlib import Path

import pytest

catkin_package = pytest.importorskip('catkin_pkg.package')
PACKAGE_XML = Path(__file__).resolve().parents[2] / 'package.xml'


def evaluated_exec_depends(environment: dict) -> dict:
    """Return {name: needed?} of package.xml's exec_depends under ``environment``."""
    package = catkin_package.parse_package(str(PACKAGE_XML))
    package.evaluate_conditions(environment)
    return {dep.name: dep.evaluated_condition for dep in package.exec_depends}


def test_optional_interfaces_are_skipped_by_default():
    needed = evaluated_exec_depends({'ROS_VERSION': '2'})
    assert needed['px4_msgs'] is False and needed['mavros_msgs'] is False
    assert needed['rclpy'] is True


def test_each_feature_switches_on_its_own_interface():
    assert evaluated_exec_depends({'FLMPC_WITH_PX4': '1'})['px4_msgs'] is True
    assert evaluated_exec_depends({'FLMPC_WITH_PX4': '1'})['mavros_msgs'] is False
    assert evaluated_exec_depends({'FLMPC_WITH_MAVROS': '1'})['mavros_msgs'] is True
