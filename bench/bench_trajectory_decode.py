"""How fast the controller takes in a reference (issue 10 item 9): points_from_cdr on the serialized
message against rclpy's deserialization into Python objects (what the controller did before), in the
same run. Prints points per CPU second (process time: on a loaded machine wall time measures the other jobs);
the target is >= 1M points/s at 300,001 points.

    .venv/bin/python bench/bench_trajectory_decode.py
"""
from __future__ import annotations

import time

from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.trajectories import discretise, make_trajectory
from wmr_control.trajectory_msgs_codec import points_from_cdr, points_to_cdr


def serialized(count: int) -> bytes:
    """A serialized reference of `count` points on the paper's circle (points_to_cdr: the message
    classes take about as long to build as to deserialize)."""
    return points_to_cdr(discretise(make_trajectory('circle', duration_s=(count - 1) / 100), 100.0))


def best_of(function, repeat: int = 3) -> float:
    return min(_timed(function) for _ in range(repeat))


def _timed(function, clock=time.process_time) -> float:
    """CPU seconds of one call: on a shared machine the wall time mostly measures the other jobs."""
    start = clock()
    function()
    return clock() - start


def main() -> None:
    small = serialized(20_001)
    baseline_s = _timed(lambda: deserialize_message(small, MultiDOFJointTrajectory))
    numpy_s = best_of(lambda: points_from_cdr(small, frame_id='odom'))
    print(f'20,001 points: rclpy deserialize {20_001 / baseline_s:,.0f} points/s, points_from_cdr '
          f'{20_001 / numpy_s:,.0f} points/s ({baseline_s / numpy_s:,.0f}x)')
    for count in (300_001, 1_000_001):
        raw = serialized(count)
        seconds = best_of(lambda: points_from_cdr(raw, frame_id='odom'))
        print(f'{count:,} points ({len(raw) / 1e6:.0f} MB): points_from_cdr {seconds * 1e3:.0f} ms, '
              f'{count / seconds:,.0f} points/s')


if __name__ == '__main__':
    main()
