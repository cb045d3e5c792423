"""hw_bridge's per-sample Python alone: COBS framing, message decoding, BridgeCore's checks and the odometry.

TELEMETRY frames as the board sends them (two per read, as a 500 Hz stream polled every 4 ms gives
them) go through FrameDecoder.feed, decode_message and BridgeCore.on_message, every check included;
printed: CPU µs per sample (this thread) and what 500 samples/s of that is in % of one core, the
share of hw_bridge's CPU (docs/robot.md §6) that is the per-sample work, not the executor and
messaging around it.

    .venv/bin/python bench/bench_bridge_core.py [--samples 20000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_control.model import load_robot_params  # noqa: E402
from wmr_hw_bridge.bridge_core import BridgeConfig, BridgeCore  # noqa: E402
from wmr_hw_bridge.framing import FrameDecoder  # noqa: E402
from wmr_hw_bridge.messages import (  # noqa: E402
    ControlMode, FaultFlag, MessageCounters, StatusFlag, Telemetry, decode_message, encode_message)
from wmr_hw_bridge.motor_model import DriveLimits, MotorParams  # noqa: E402
from wmr_hw_bridge.wheel_odometry import WheelOdometry  # noqa: E402

TELEMETRY_HZ = 500
PERIOD_US = 1_000_000 // TELEMETRY_HZ


def stream(samples: int) -> list[bytes]:
    """The bytes of `samples` TELEMETRY frames, two frames per read."""
    frames = [encode_message(Telemetry(PERIOD_US * i, 10 * i, 12 * i, 5.0, 6.0, 0.5, 0.6, 12.0,
                                       StatusFlag(0), FaultFlag(0)), i % 65536) for i in range(samples)]
    return [b''.join(frames[i:i + 2]) for i in range(0, samples, 2)]


def per_sample_us(reads: list[bytes], samples: int) -> float:
    robot = load_robot_params()
    config = BridgeConfig(ControlMode.TORQUE, 0.1, 20.0, 200, TELEMETRY_HZ, robot.torque_limit_nm,
                          telemetry_timeout_s=0.1, duty_feedforward_full_nm=1.0,
                          drive_limits=DriveLimits(6.0, 30.0, 50.0))
    motor = MotorParams(resistance_ohm=0.9, torque_constant_nm_per_a=0.035, back_emf_v_s_per_rad=0.035, gear_ratio=30)
    core = BridgeCore(config, WheelOdometry.from_robot_params(robot), motor, lambda message: 1)
    decoder, counters, produced = FrameDecoder(), MessageCounters(), 0
    start = time.thread_time()
    for k, data in enumerate(reads):
        for frame in decoder.feed(data):
            produced += core.on_message(decode_message(frame, counters), 2 * PERIOD_US * k / 1e6, frame.seq) is not None
    elapsed = time.thread_time() - start
    if produced != samples:
        raise RuntimeError(f'{produced} of {samples} samples came out')
    return elapsed / samples * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=20000)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    reads = stream(args.samples)
    figures = [per_sample_us(reads, args.samples) for _ in range(args.repeat)]
    median = statistics.median(figures)
    print(f'per sample: {median:.1f} µs of CPU (median of {", ".join(f"{f:.1f}" for f in figures)}); '
          f'at {TELEMETRY_HZ} Hz {median * TELEMETRY_HZ / 1e4:.1f} % of one core; load average {os.getloadavg()[0]:.1f}')


if __name__ == '__main__':
    main()
