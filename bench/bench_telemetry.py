"""Serial-link figures through real pseudo-terminals (prints them; nothing is asserted).

1. Link level: `mock_board` as a child process streams TELEMETRY at 1 kHz (throttled to 921600 baud)
   into a LinkManager polled every millisecond here: frames received against frames sent, sequence
   gaps counted by the decoder, frames lost counted from the 1 ms timestamp steps, host CPU.
2. Node level, three processes as on the robot: `mock_board --log-commands`, `hw_bridge`
   (telemetry_hz 1000) and this one publishing cmd_wheel_effort at 200 Hz like a controller:
   command-to-wire latency (publish here -> frame decoded by the board, both on CLOCK_MONOTONIC),
   the bridge's own counters from its diagnostics over the window, the odom rate seen here.

Usage: python bench/bench_telemetry.py [seconds per part, default 10]
"""
from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from wmr_common.node_runtime import make_executor
from wmr_common.ros_domain import claim_domain
from wmr_hw_bridge.link import LinkManager
from wmr_hw_bridge.messages import Telemetry

TELEMETRY_HZ = 1000
COMMAND_HZ = 200
COMMAND_LINE = re.compile(r'WheelTorqueCommand\(left_nm=([^,]+),.* monotonic ([0-9.]+)')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
if 'ROS_DOMAIN_ID' not in os.environ:   # a free domain, held until the bench ends (wmr_common/ros_domain.py)
    DOMAIN = claim_domain()
    os.environ['ROS_DOMAIN_ID'] = str(DOMAIN.domain_id)


def wait_for_path(path: Path, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.is_symlink():
        if time.monotonic() > deadline:
            raise RuntimeError(f'{path} never appeared')
        time.sleep(0.01)


def link_level(folder: Path, duration_s: float) -> None:
    link_path = folder / 'usb-bench-board-if00'
    child = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link_path),
                              '--telemetry-hz', str(TELEMETRY_HZ)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == str(link_path)
        link = LinkManager(str(link_path))
        while not link.connected:
            link.poll()
            time.sleep(0.001)
        time.sleep(0.2)   # let the stream settle, then count
        link.poll()
        stamps, cpu0, wall0 = [], time.process_time(), time.monotonic()
        gaps0 = link.state().framing.sequence_gaps
        while time.monotonic() - wall0 < duration_s:
            stamps += [r.message.timestamp_us for r in link.poll() if isinstance(r.message, Telemetry)]
            time.sleep(0.001)
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
        state = link.state()
        link.close()
    finally:
        child.terminate()
        board_summary = [line for line in child.communicate(timeout=20)[0].splitlines() if ' exit ' in line]
    steps = [(b - a) % (1 << 32) for a, b in zip(stamps, stamps[1:])]
    lost = sum(step // 1000 - 1 for step in steps)
    print(f'link level, {TELEMETRY_HZ} Hz for {wall:.1f} s: {len(stamps)} TELEMETRY received '
          f'({len(stamps) / wall:.1f}/s), {lost} lost by timestamp, '
          f'{state.framing.sequence_gaps - gaps0} sequence gaps, {state.framing.crc_errors} CRC and '
          f'{state.framing.framing_errors} framing errors; host CPU {100 * cpu / wall:.1f} % '
          f'(poll every 1 ms, {state.framing.bytes / wall / 1e3:.1f} kB/s); board: {board_summary[0].split(" exit ")[1]}')


class Commander(Node):
    """Publishes cmd_wheel_effort with a unique torque per message; records odom and diagnostics."""

    def __init__(self, context) -> None:
        super().__init__('bench_commander', context=context)
        self.pub = self.create_publisher(JointState, 'cmd_wheel_effort', QoSProfile(depth=1))
        self.odom = 0
        self.diagnostics = None
        self.create_subscription(Odometry, 'odom', self._on_odom, QoSProfile(depth=100))
        self.create_subscription(DiagnosticArray, 'diagnostics', self._on_diagnostics, QoSProfile(depth=10))
        self.sent: dict[float, float] = {}
        self.k = 0

    def _on_odom(self, msg) -> None:
        self.odom += 1

    def _on_diagnostics(self, msg) -> None:
        self.diagnostics = {kv.key: kv.value for kv in msg.status[0].values}

    def publish_next(self) -> None:
        self.k += 1
        left = (self.k % 2000) / 4096   # exact in float32, unique over 10 s at 200 Hz
        msg = JointState(name=['left_wheel_joint', 'right_wheel_joint'], effort=[left, -left])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.sent[left] = time.monotonic()
        self.pub.publish(msg)


def latest_diagnostics(commander: Commander, executor) -> dict:
    """The bridge's next diagnostics message (it publishes once a second)."""
    commander.diagnostics = None
    while commander.diagnostics is None:
        executor.spin_once(timeout_sec=0.05)
    return commander.diagnostics


def node_level(folder: Path, duration_s: float) -> None:
    link_path = folder / 'usb-bench-board2-if00'
    board_log = folder / 'board.log'
    with open(board_log, 'w') as output:
        board = subprocess.Popen([sys.executable, '-m', 'wmr_sim_stub.mock_board', '--link', str(link_path),
                                  '--log-commands'], stdout=output, text=True)
    wait_for_path(link_path)
    bridge = subprocess.Popen([sys.executable, '-m', 'wmr_hw_bridge.bridge_node', '--ros-args',
                               '-p', f'device:={link_path}', '-p', f'telemetry_hz:={TELEMETRY_HZ}'])
    context = Context()
    rclpy.init(context=context, args=[])
    executor = make_executor(context)
    commander = Commander(context)
    executor.add_node(commander)
    try:
        deadline = time.monotonic() + 30
        while commander.odom < 100:   # discovery and the handshake
            if time.monotonic() > deadline:
                raise RuntimeError('hw_bridge never published odometry')
            executor.spin_once(timeout_sec=0.01)
        before = latest_diagnostics(commander, executor)
        commander.sent.clear()
        odom0, start, next_publish = commander.odom, time.monotonic(), 0.0
        while time.monotonic() - start < duration_s:
            if time.monotonic() >= next_publish:
                commander.publish_next()
                next_publish = time.monotonic() + 1.0 / COMMAND_HZ
            executor.spin_once(timeout_sec=0.001)
        wall = time.monotonic() - start
        odom_rate = (commander.odom - odom0) / wall
        after = latest_diagnostics(commander, executor)
    finally:
        bridge.terminate()
        bridge.wait(timeout=20)
        board.terminate()
        board.wait(timeout=20)
        executor.remove_node(commander)
        commander.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
    arrivals: dict[float, float] = {}
    for line in board_log.read_text().splitlines():
        match = COMMAND_LINE.search(line)
        if match:
            arrivals.setdefault(float(match.group(1)), float(match.group(2)))
    latencies = sorted(1e3 * (arrivals[v] - t) for v, t in commander.sent.items() if v in arrivals)
    missing = len(commander.sent) - len(latencies)
    p99 = latencies[int(0.99 * (len(latencies) - 1))]
    print(f'node level, hw_bridge process at telemetry_hz {TELEMETRY_HZ}, {COMMAND_HZ} Hz commands for {wall:.1f} s:')
    print(f'  command-to-wire latency (publish -> decoded on the board): median {statistics.median(latencies):.2f} ms, '
          f'p90 {latencies[int(0.9 * (len(latencies) - 1))]:.2f} ms, p99 {p99:.2f} ms, max {latencies[-1]:.2f} ms '
          f'over {len(latencies)} commands ({missing} never seen on the wire)')
    delta = {name: int(after[name]) - int(before[name]) for name in (
        'telemetry', 'rx_sequence_gaps', 'rx_crc_errors', 'rx_framing_errors', 'telemetry_refused')}
    print(f'  bridge, from its diagnostics just before and after the window: {delta["telemetry"]} TELEMETRY, '
          f'{delta["rx_sequence_gaps"]} sequence gaps, {delta["rx_crc_errors"]} CRC / {delta["rx_framing_errors"]} '
          f'framing errors, {delta["telemetry_refused"]} refused; last telemetry_rate_hz {after["telemetry_rate_hz"]}, '
          f'timestamp delay over the fastest frame mean/max {after["telemetry_delay_mean_ms"]}/'
          f'{after["telemetry_delay_max_ms"]} ms; odom seen here {odom_rate:.0f}/s')


def main() -> None:
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    with tempfile.TemporaryDirectory() as folder:
        link_level(Path(folder), duration_s)
        node_level(Path(folder), duration_s)


if __name__ == '__main__':
    main()
