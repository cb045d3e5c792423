"""Tracking stack: robot model, trajectories, DSC / AFDSC / AFNNDSC controllers and their nodes."""
