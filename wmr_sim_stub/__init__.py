"""Lockstep dynamic simulator standing in for the robot (and for Gazebo) in CI."""
