"""The bottom layer every other package may import: config files, parameters, time, diagnostics,
the node runtime and the wheel-command convention. Imports none of wmr_control, wmr_hw_bridge,
wmr_sim_stub or wmr_bringup (docs/architecture.md)."""
