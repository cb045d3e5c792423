"""Open-loop driving of sim_stub: a node that answers every lockstep step with given wheel torques.

Used by `make demo` until the tracking controller exists (`python -m wmr_sim_stub.open_loop`), by
the lockstep benchmark, and by the integration tests as the simplest lockstep peer.
"""
from __future__ import annotations

import argparse
import math
import time
from typing import Callable

from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from wmr_common.node_runtime import make_executor, spin
from wmr_common.ros_time import NS_PER_S, ns_from_stamp
from wmr_common.wheel_command import WHEEL_JOINTS

TorqueProfile = Callable[[float], tuple]  # sim time [s] -> (left, right) N·m


class OpenLoopDriver(Node):
    """Publishes cmd_wheel_effort stamped like each odom it receives (lockstep step 2)."""

    def __init__(self, profile: TorqueProfile, answer: bool = True, **node_kwargs) -> None:
        super().__init__('open_loop_driver', **node_kwargs)
        self.profile, self.answer = profile, answer
        self.odom: list[Odometry] = []
        self.command = JointState(name=list(WHEEL_JOINTS))
        self.pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        self.create_subscription(Odometry, 'odom', self._on_odom, QoSProfile(depth=10))

    def _on_odom(self, msg: Odometry) -> None:
        self.odom.append(msg)
        if self.answer:
            self.command.header = msg.header
            self.command.effort = [float(x) for x in self.profile(ns_from_stamp(msg.header.stamp) / NS_PER_S)]
            self.pub.publish(self.command)


def square_wave_turns(t: float) -> tuple[float, float]:
    """Straight for 5 s, then alternate left and right turns every 5 s."""
    if t < 5.0:
        return 0.4, 0.4
    return (0.25, 0.45) if int(t // 5) % 2 else (0.45, 0.25)


def main(argv=None) -> None:
    from wmr_sim_stub.sim_node import SimStubNode

    parser = argparse.ArgumentParser(description='Drive sim_stub open loop in lockstep and print what happened.')
    parser.add_argument('--scenario', default='friction')
    parser.add_argument('--duration', type=float, default=30.0, help='sim seconds')
    args = parser.parse_args(argv)
    context = Context()
    import rclpy

    rclpy.init(context=context, args=[])
    executor = make_executor(context)
    driver = OpenLoopDriver(square_wave_turns, context=context)
    sim = SimStubNode(context=context, parameter_overrides=[Parameter('scenario', value=args.scenario)])
    executor.add_node(driver)
    executor.add_node(sim)
    print(f'sim_stub in lockstep with an open-loop torque profile, scenario {args.scenario}, {args.duration:g} s of sim time')
    start = time.monotonic()
    try:
        spin(executor, until=lambda: sim.sim.t >= args.duration, slice_s=0.05)
        wall = time.monotonic() - start
        s, c = sim.sim.state, sim.gate.counters
        print(f'  {c.steps} steps of {sim.sim.control_period_s * 1e3:g} ms in {wall:.1f} s wall '
              f'({sim.sim.t / wall:.1f}x real time); answered {c.answered}, missed {c.missed}, ignored {c.ignored}')
        print(f'  final pose x = {s.x:.3f} m, y = {s.y:.3f} m, yaw = {math.degrees(s.theta):.1f} deg; '
              f'speed {s.v:.3f} m/s, yaw rate {s.omega:.3f} rad/s')
        print(f'  lateral slip speed {s.eta_dot * 1e3:.2f} mm/s (slip angle {math.atan2(s.eta_dot, s.v):.4f} rad), '
              f'total side-slip {s.eta * 1e3:.1f} mm')
    finally:
        for node in (driver, sim):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)


if __name__ == '__main__':
    main()
