"""Issue 11 (robustness): the estimator loop on plants and sensors it was not tuned on.

The offline closed loop (wmr_bringup/offline.py, proven equal to the lockstep graph) with
`sensors='robot'`, AFNNDSC, robust gains, friction circle, seed 11: the default robot sensors and
then one change at a time (no standstill before the run, a large gyro bias and IMU tilt, slow or fast
late noisy fixes with 10 % outliers, a heavier or lighter robot than robot.yaml, odometry at 100 or
50 Hz). Prints per case the TRUE max |e_x| / |e_y| of the controller and the estimator's position RMS /
max and η̇ RMS over the second half, and the refused/gated counts: an estimate that stays sane and a
loop that tracks is the pass mark (docs/estimation.md §7.2). The node-level inputs (zero covariances,
IMU rates and stamps, frames, bytes) are integration tests (test/integration/test_state_estimator.py).

    .venv/bin/python bench/bench_estimator_inputs.py [--duration 30] [--only SUBSTRING ...]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_bringup.metrics import compute_metrics  # noqa: E402
from wmr_bringup.offline import TRACE_FIELDS, simulate_closed_loop  # noqa: E402
from wmr_control.model import load_robot_params  # noqa: E402
from wmr_control.tracking import ControllerConfig  # noqa: E402
from wmr_control.trajectories import discretise, make_trajectory  # noqa: E402
from wmr_sim_stub.plant import scenario_by_name  # noqa: E402
from wmr_sim_stub.sensors import RobotSensorConfig  # noqa: E402

BASE = RobotSensorConfig()
FRICTION = scenario_by_name('friction')
BIASED = replace(BASE, gyro_bias_std_rad_s=math.radians(0.5), mount_roll_rad=math.radians(4.0),
                 mount_pitch_rad=math.radians(-3.0))
BAD_FIXES = dict(fix_latency_s=0.3, fix_position_std_m=0.05, fix_outlier_rate=0.1)
CASES = {  # name: (scenario, sensor config, start delay [s], control period [s])
    'default robot sensors': (FRICTION, BASE, 1.0, 0.005),
    'no standstill before the run': (FRICTION, BASE, 0.0, 0.005),
    'gyro bias sigma 0.5 deg/s, IMU tilt 4 / -3 deg': (FRICTION, BIASED, 1.0, 0.005),
    'the same, no standstill': (FRICTION, BIASED, 0.0, 0.005),
    'fixes 1 Hz, 0.3 s late, 5 cm, 10 % outliers': (FRICTION, replace(BASE, fix_rate_hz=1.0, **BAD_FIXES), 1.0, 0.005),
    'fixes 30 Hz, 0.3 s late, 5 cm, 10 % outliers': (FRICTION, replace(BASE, fix_rate_hz=30.0, **BAD_FIXES), 1.0, 0.005),
    'no fixes': (FRICTION, replace(BASE, fix_rate_hz=0.0), 1.0, 0.005),
    'robot 1.5x heavier (m, J)': (replace(FRICTION, name='heavy', mass_scale=1.5, inertia_scale=1.5), BASE, 1.0, 0.005),
    'robot 0.7x lighter (m, J)': (replace(FRICTION, name='light', mass_scale=0.7, inertia_scale=0.7), BASE, 1.0, 0.005),
    'odometry and control at 100 Hz': (FRICTION, BASE, 1.0, 0.01),
    'odometry and control at 50 Hz': (FRICTION, BASE, 1.0, 0.02),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='seconds of reference (window: second half)')
    parser.add_argument('--only', nargs='*', default=[], help='cases whose name contains one of these')
    args = parser.parse_args()
    robot = load_robot_params()
    points = discretise(make_trajectory('circle', duration_s=args.duration), 100)
    window = (args.duration / 2, args.duration)
    print(f'load average {os.getloadavg()[0]:.1f}; friction circle, seed 11, {args.duration:g} s, window '
          f'{window[0]:g}-{window[1]:g} s; true errors [mm], eta_dot [mm/s]')
    print(f'{"case":48s} {"max|e_x| / |e_y|":>18s} {"est RMS / max":>15s} {"eta RMS":>8s} {"CPU s":>6s}')
    for name, (scenario, sensors, delay, period) in CASES.items():
        if args.only and not any(o in name for o in args.only):
            continue
        trace: list = []
        started = time.process_time()
        run = simulate_closed_loop(robot, ControllerConfig(), points, scenario, args.duration, seed=11,
                                   control_period_s=period, sensors='robot', robot_sensors=sensors,
                                   start_delay_s=delay, trace=trace)
        cpu = time.process_time() - started
        metrics = compute_metrics(run, window)
        rows = np.array(trace)
        col = {f: i for i, f in enumerate(TRACE_FIELDS)}
        steady = rows[(rows[:, col['t']] >= window[0]) & (rows[:, col['t']] <= window[1])]
        error = np.hypot(steady[:, col['est_x']] - steady[:, col['x']], steady[:, col['est_y']] - steady[:, col['y']])
        eta = steady[:, col['est_lateral_speed']] - steady[:, col['lateral_speed']]
        finite = bool(np.isfinite(rows[:, col['est_x']:col['var_lateral_speed'] + 1]).all())
        print(f'{name:48s} {1e3 * metrics.max_e_x_m:8.2f} / {1e3 * metrics.max_e_y_m:6.2f} '
              f'{1e3 * math.sqrt(np.mean(error ** 2)):6.2f} / {1e3 * error.max():6.2f} '
              f'{1e3 * math.sqrt(np.mean(eta ** 2)):8.2f} {cpu:6.1f}' + ('' if finite else '  NON-FINITE ESTIMATE'),
              flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
