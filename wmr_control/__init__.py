"""Tracking stack: robot model, trajectories, DSC / AFDSC / AFNNDSC controllers and their nodes."""
from wmr_common.stop_signals import stop_requests_from_start

stop_requests_from_start()   # a node executable takes SIGINT/SIGTERM/SIGHUP as a stop from here on
