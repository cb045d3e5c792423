"""`estimator_controller`: state_estimator and the controller in one process, on one executor (docs/robot.md §6).

The two nodes as they are (StateEstimatorNode, ControllerNode), wired as tracking.launch.py wires
them with estimator:=true: the controller tracks the estimate (its `odom` remapped to
`odometry/filtered`), takes no IMU of its own (`use_imu` false) and its lateral slip from the estimate
(`slip_source` odom). Those three are fixed here, on the controller alone; every other parameter
comes from the process's command line (--params-file, -p) and each node takes the ones it declares:
only `use_imu` and `world_frame` are in both tables: the command line's `use_imu` is the estimator's,
and `world_frame` is the frame of both (the estimate's and the reference's, docs/robot.md). One process instead of
two saves an interpreter, a DDS participant and a hand-over between processes for every estimate;
whether that buys a share of a Nano core is measured by bench/bench_nano_budget.py --one-process.
"""
from __future__ import annotations

import sys

from rclpy.parameter import Parameter

from wmr_common.node_runtime import run_nodes
from wmr_control.controller_node import ControllerNode
from wmr_control.estimator_node import StateEstimatorNode

CONTROLLER_REMAPPINGS = ('odom:=odometry/filtered',)
CONTROLLER_FIXED = (Parameter('use_imu', value=False), Parameter('slip_source', value='odom'))


def make_nodes(cli_args: list[str] | None = None, **node_kwargs) -> list:
    """[state_estimator, controller], both given cli_args (a node's own --ros-args; None: the process's)."""
    estimator = StateEstimatorNode(cli_args=cli_args, **node_kwargs)
    controller_args = list(cli_args or ['--ros-args'])
    for remapping in CONTROLLER_REMAPPINGS:
        controller_args += ['-r', remapping]
    try:
        controller = ControllerNode(cli_args=controller_args, parameter_overrides=list(CONTROLLER_FIXED), **node_kwargs)
    except BaseException:
        estimator.destroy_node()
        raise
    return [estimator, controller]


def main(args=None) -> None:
    sys.exit(run_nodes(make_nodes, args))


if __name__ == '__main__':
    main()
