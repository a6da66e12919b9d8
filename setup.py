from glob import glob

from setuptools import find_packages
from setuptools import setup

package_name = 'flmpc_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config',
         sorted(glob('config/*.yaml') + glob('config/*.xml'))),
        ('share/' + package_name + '/config/scenarios',
         sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.py'))),
    ],
    # rclpy and the ROS message packages come from ROS (apt on a Jazzy install,
    # the ros-jazzy-* wheels in requirements.txt otherwise), not from here.
    install_requires=[
        'numpy',
        'scipy',
        'osqp',
        'daqp',
        'numba',
        'pyyaml',
        'pymavlink',
        'matplotlib',
        'rosbags',
        'pyulog',
    ],
    zip_safe=True,
    maintainer='flmpc_ros maintainers',
    maintainer_email='maintainers@flmpc-ros.invalid',
    description='Feedback-linearization MPC for quadrotor attitude control on ROS 2.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'flmpc-reproduce = flmpc_ros.sim.reproduce:main',
            'flmpc-bench = flmpc_ros.bench.cli:main',
            'controller = flmpc_ros.ros.controller_node:main',
            'sim_node = sim_node.sim_node:main',
            'reference = sim_node.reference:main',
            'flmpc-closed-loop = flmpc_ros.ros.closed_loop:main',
            'mavlink_bridge = msg_bridge.bridge:main',
            'px4_dds_bridge = msg_bridge.px4_dds_bridge:main',
            'recorder = flmpc_ros.ros.recorder:main',
            'flmpc-replay = flmpc_ros.replay.cli:main',
            'flmpc-identify = flmpc_ros.identify.cli:main',
        ],
    },
)
