"""ament_python build of the `wmr` package (colcon, `ros2 run wmr ...`) and pip install."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'wmr'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['wmr_common*', 'wmr_control*', 'wmr_hw_bridge*', 'wmr_sim_stub*', 'wmr_bringup*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.py')),
    ],
    install_requires=['setuptools', 'numpy>=1.26', 'pyserial', 'PyYAML', 'mcap', 'mcap-ros2-support', 'matplotlib'],
    extras_require={'test': ['pytest', 'hypothesis', 'cobs', 'crc']},
    zip_safe=True,
    maintainer='wmr maintainers',
    maintainer_email='maintainers@wmr.invalid',
    description='DSC / AFDSC / AFNNDSC trajectory tracking for a slipping differential-drive robot',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'sim_stub = wmr_sim_stub.sim_node:main',
            'trajectory_publisher = wmr_control.trajectory_node:main',
            'controller = wmr_control.controller_node:main',
            'recorder = wmr_bringup.recorder_node:main',
            'wmr = wmr_bringup.cli:main',
            'hw_bridge = wmr_hw_bridge.bridge_node:main',
            'mock_board = wmr_sim_stub.mock_board:main',
            'imu_driver = wmr_hw_bridge.imu_node:main',
            'state_estimator = wmr_control.estimator_node:main',
            'estimator_controller = wmr_control.estimator_controller:main',
        ],
    },
)
