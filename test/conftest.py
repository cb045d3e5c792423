"""Test-wide ROS environment: localhost-only discovery, a domain of this run's own, logs in build/.

Set before any test imports rclpy, so every node of the suite (in-process or in a child process,
which inherits the environment) stays on this machine and off other runs' graphs.
"""
import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
os.environ.setdefault('ROS_LOG_DIR', str(REPO / 'build' / 'ros_log'))
Path(os.environ['ROS_LOG_DIR']).mkdir(parents=True, exist_ok=True)
