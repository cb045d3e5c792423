"""How fast the controller takes in a reference (issue 10 item 9): points_from_cdr on the serialized
message against rclpy's deserialization into Python objects (what the controller did before), in the
same run. Prints points per CPU second (process time: on a loaded machine wall time measures the other jobs);
the target is >= 1M points/s at 300,001 points.

    .venv/bin/python bench/bench_trajectory_decode.py
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from trajectory_msgs.msg import MultiDOFJointTrajectory

from wmr_control.trajectories import discretise, make_trajectory
from wmr_control.trajectory_msgs_codec import POINT_DTYPE, points_from_cdr, trajectory_to_msg


def serialized(count: int) -> bytes:
    """A valid serialized reference of `count` points on a circle (points built with numpy: the
    message classes take about as long to build as to deserialize)."""
    two = serialize_message(trajectory_to_msg(discretise(make_trajectory('circle', duration_s=0.01), 100.0),
                                              frame_id='map_frame'))   # points start 8-byte aligned
    header_end = 4 + 44   # encapsulation, stamp, frame_id, joint_names; then the point count
    points = np.zeros(count, POINT_DTYPE)
    t = np.arange(count) * 0.01
    points['transforms'] = points['velocities'] = points['accelerations'] = 1
    points['translation'][:, 0], points['translation'][:, 1] = 5 * np.cos(t / 5), 5 * np.sin(t / 5)
    points['rotation'][:, 2], points['rotation'][:, 3] = np.sin((t / 5 + np.pi / 2) / 2), np.cos((t / 5 + np.pi / 2) / 2)
    points['linear_velocity'][:, 0], points['linear_velocity'][:, 1] = -np.sin(t / 5), np.cos(t / 5)
    points['angular_velocity'][:, 2] = 0.2
    points['sec'], points['nanosec'] = np.divmod(np.arange(count) * 10_000_000, 1_000_000_000)
    return two[:header_end] + np.uint32(count).tobytes() + points.tobytes()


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
    numpy_s = best_of(lambda: points_from_cdr(small, frame_id='map_frame'))
    print(f'20,001 points: rclpy deserialize {20_001 / baseline_s:,.0f} points/s, points_from_cdr '
          f'{20_001 / numpy_s:,.0f} points/s ({baseline_s / numpy_s:,.0f}x)')
    for count in (300_001, 1_000_001):
        raw = serialized(count)
        seconds = best_of(lambda: points_from_cdr(raw, frame_id='map_frame'))
        print(f'{count:,} points ({len(raw) / 1e6:.0f} MB): points_from_cdr {seconds * 1e3:.0f} ms, '
              f'{count / seconds:,.0f} points/s')


if __name__ == '__main__':
    main()
