"""Lockstep dynamic simulator standing in for the robot (and for Gazebo) in CI."""
from wmr_common.stop_signals import stop_requests_from_start

stop_requests_from_start()   # a node executable takes SIGINT/SIGTERM/SIGHUP as a stop from here on
