"""Issue 11 (robustness): the estimator loop on plants and sensors it was not tuned on.

The offline closed loop (wmr_bringup/offline.py, proven equal to the lockstep graph) with
`sensors='robot'`, AFNNDSC, robust gains, friction circle (or lemniscate), seed 11: the default robot
sensors and then one change at a time: no standstill before the run; the plant heavier, lighter, on
other tyres, or with a wheel radius / track off robot.yaml's (the encoders mis-measure); the IMU
biased, tilted, mis-scaled, slower than the odometry, lagging or without attitude; fixes slow, fast,
late, noisier than they claim, with outliers, stopping half-way, frozen (the same pose re-sent) or
offset for a third of the run (a localiser jump); odometry noisier or coarser, at 100 or 50 Hz; and
combinations of these (the harsh cases: docs/estimation.md §7.2). Prints per case the TRUE max |e_x| / |e_y| of the controller, the estimator's position
RMS / max and η̇ RMS over the second half, the fixes accepted / gated (refused and late besides, when
any) and the lateral accelerometer samples gated. A case FAILS when the estimate goes non-finite, the
loop loses the path (true max error > 5 cm) or the filter stops accepting fixes for good (none
accepted over the last quarter while they still come): docs/estimation.md §7.2. The node-level inputs
(zero covariances, IMU rates and stamps, frames, bytes) are integration tests
(test/integration/test_state_estimator.py).

    .venv/bin/python bench/bench_estimator_inputs.py [--duration 30] [--trajectory circle|lemniscate|line|room|corridor]
        [--seed 11] [--only SUBSTRING ...]
        [--set NAME=VALUE ...]   (an estimator.* value for every case, e.g. distance_scale_std=0.03)
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_estimator import CASES as ISSUE_CASES, estimator_overrides  # noqa: E402
from wmr_bringup.metrics import compute_metrics  # noqa: E402
from wmr_bringup.offline import TRACE_FIELDS, ImuDelivery, simulate_closed_loop  # noqa: E402
from wmr_control.estimation.config import EstimatorConfig  # noqa: E402
from wmr_control.model import load_robot_params  # noqa: E402
from wmr_control.tracking import ControllerConfig  # noqa: E402
from wmr_control.trajectories import discretise, make_trajectory  # noqa: E402
from wmr_sim_stub.plant import scenario_by_name  # noqa: E402
from wmr_sim_stub.sensors import RobotSensorConfig, lockstep_fix_hold_s  # noqa: E402

LOST_PATH_M = 0.05          # a true max error above this: the loop lost the path
START_POSES = {trajectory: start for trajectory, _, start, _ in ISSUE_CASES}   # bench_estimator.py's
WAYPOINT_PATHS = ('room', 'corridor')   # their own duration (the --duration is the analytic paths')
START_POSES.update({name: tuple(make_trajectory(name).sample(0.0)[1:4]) for name in ('line', *WAYPOINT_PATHS)})   # on the path


class Case(NamedTuple):
    """One condition: what differs from the default robot (friction circle, robot sensors, 200 Hz)."""

    sensors: dict = {}                  # RobotSensorConfig fields
    plant: dict = {}                    # Scenario fields on top of `friction`
    start_delay_s: float = 1.0          # at rest before the reference (the standstill calibration)
    control_period_s: float = 0.005     # odometry, estimator and controller period
    imu: ImuDelivery = ImuDelivery()
    encoder_ticks_scale: float = 1.0    # encoder resolution over robot.yaml's
    fixes_stop_half_way: bool = False   # the localiser fails at the window's start
    fixes_offset_m: tuple = ()          # (x, y): the fixes of the run's second third are off by this (a localiser jump)
    fixes_freeze: bool = False          # the localiser re-sends its last pose from half-way for a sixth of the run
    imu_fault: str = ''                 # one of wmr_sim_stub.sensors.IMU_FAULTS


BIASED = dict(gyro_bias_std_rad_s=math.radians(0.5), mount_roll_rad=math.radians(4.0), mount_pitch_rad=math.radians(-3.0))
BAD_FIXES = dict(fix_latency_s=0.3, fix_position_std_m=0.05, fix_outlier_rate=0.1)
AMCL_LIKE = dict(fix_rate_hz=5.0, fix_latency_s=0.15, fix_position_std_m=0.03)
NO_FIXES = dict(fix_rate_hz=0.0)
HEAVY_SLIPPERY = dict(mass_scale=1.5, inertia_scale=1.5, grip_scale=0.7)
CASES = {
    'default robot sensors': Case(),
    'no standstill before the run': Case(start_delay_s=0.0),
    # the plant
    'robot 1.5x heavier (m, J)': Case(plant=dict(mass_scale=1.5, inertia_scale=1.5)),
    'robot 0.7x lighter (m, J)': Case(plant=dict(mass_scale=0.7, inertia_scale=0.7)),
    'robot 2x heavier (m, J)': Case(plant=dict(mass_scale=2.0, inertia_scale=2.0)),
    'robot 0.5x lighter (m, J)': Case(plant=dict(mass_scale=0.5, inertia_scale=0.5)),
    'tyres grip 0.5x': Case(plant=dict(grip_scale=0.5)),
    'tyres grip 2x': Case(plant=dict(grip_scale=2.0)),
    '2x heavier on grip 0.5x tyres': Case(plant=dict(mass_scale=2.0, inertia_scale=2.0, grip_scale=0.5)),
    '0.5x lighter on grip 2x tyres': Case(plant=dict(mass_scale=0.5, inertia_scale=0.5, grip_scale=2.0)),
    'robot.yaml wheel radius +1 %': Case(sensors=dict(radius_error=0.01)),
    'robot.yaml wheel radius -2 %': Case(sensors=dict(radius_error=-0.02)),
    'robot.yaml track +2 %': Case(sensors=dict(track_error=0.02)),
    'robot.yaml track -1 %, radius +1 %': Case(sensors=dict(track_error=-0.01, radius_error=0.01)),
    'robot.yaml radius +1 %, no fixes': Case(sensors=dict(radius_error=0.01, fix_rate_hz=0.0)),
    'robot.yaml track +2 %, no fixes': Case(sensors=dict(track_error=0.02, fix_rate_hz=0.0)),
    # the IMU
    'gyro bias sigma 0.5 deg/s, IMU tilt 4 / -3 deg': Case(sensors=BIASED),
    'the same, no standstill': Case(sensors=BIASED, start_delay_s=0.0),
    'accelerometer bias sigma 0.3 m/s2': Case(sensors=dict(accel_bias_std_m_s2=0.3)),
    'accelerometer bias sigma 0.3 m/s2, no fixes': Case(sensors=dict(accel_bias_std_m_s2=0.3, fix_rate_hz=0.0)),
    'IMU tilt 8 / -6 deg': Case(sensors=dict(mount_roll_rad=math.radians(8.0), mount_pitch_rad=math.radians(-6.0))),
    'gyro scale error +2 %': Case(sensors=dict(gyro_scale_error=0.02)),
    'gyro scale error +2 %, no fixes': Case(sensors=dict(gyro_scale_error=0.02, fix_rate_hz=0.0)),
    'IMU at 100 Hz (odometry 200 Hz)': Case(imu=ImuDelivery(rate_hz=100.0)),
    'IMU at 50 Hz (odometry 200 Hz)': Case(imu=ImuDelivery(rate_hz=50.0)),
    'IMU without attitude, tilt 4 / -3 deg': Case(sensors=BIASED, imu=ImuDelivery(attitude=False)),
    'IMU without attitude, tilt 4 / -3 deg, no fixes': Case(sensors={**BIASED, 'fix_rate_hz': 0.0},
                                                            imu=ImuDelivery(attitude=False)),
    'IMU lagging 20 ms': Case(imu=ImuDelivery(lag_s=0.02)),
    'IMU lagging 40 ms': Case(imu=ImuDelivery(lag_s=0.04)),
    'IMU lagging 40 ms, no fixes': Case(sensors=dict(fix_rate_hz=0.0), imu=ImuDelivery(lag_s=0.04)),
    'accelerometer stuck (gyro working)': Case(imu_fault='accel_stuck'),
    'accelerometer stuck, no fixes': Case(sensors=dict(fix_rate_hz=0.0), imu_fault='accel_stuck'),
    'accelerometer reads zeros': Case(imu_fault='accel_zero'),
    'accelerometer reads zeros, no fixes': Case(sensors=dict(fix_rate_hz=0.0), imu_fault='accel_zero'),
    'accelerometer x, y clipped at 0.5 m/s2': Case(imu_fault='accel_clipped'),
    'accelerometer x, y clipped at 0.5 m/s2, no fixes': Case(sensors=dict(fix_rate_hz=0.0), imu_fault='accel_clipped'),
    # the fixes
    'no fixes': Case(sensors=dict(fix_rate_hz=0.0)),
    'fixes 1 Hz, 0.3 s late, 5 cm, 10 % outliers': Case(sensors=dict(fix_rate_hz=1.0, **BAD_FIXES)),
    'fixes 30 Hz, 0.3 s late, 5 cm, 10 % outliers': Case(sensors=dict(fix_rate_hz=30.0, **BAD_FIXES)),
    'fixes 0.5 s late': Case(sensors=dict(fix_latency_s=0.5)),
    'fixes 0.9 s late': Case(sensors=dict(fix_latency_s=0.9)),
    'fixes claim 2 cm, are 6 cm': Case(sensors=dict(fix_position_std_m=0.06, fix_covariance_scale=1 / 9)),
    'fixes 20 % outliers': Case(sensors=dict(fix_outlier_rate=0.2)),
    'fixes 2 Hz': Case(sensors=dict(fix_rate_hz=2.0)),
    'fixes 50 Hz': Case(sensors=dict(fix_rate_hz=50.0)),
    'fixes stop half-way': Case(fixes_stop_half_way=True),
    'fixes 5 Hz, 0.15 s late, 3 cm (AMCL-like)': Case(sensors=AMCL_LIKE),
    'fixes frozen for 5 s': Case(fixes_freeze=True),
    'fixes frozen for 5 s, AMCL-like': Case(sensors=AMCL_LIKE, fixes_freeze=True),
    'fixes frozen for 5 s, at 50 Hz': Case(sensors=dict(fix_rate_hz=50.0), fixes_freeze=True),
    'fixes 5 cm off for 10 s (a localiser jump)': Case(fixes_offset_m=(0.035, -0.035)),
    'fixes 8 cm off for 10 s': Case(fixes_offset_m=(0.08, 0.0)),
    # combinations (the harsh sweep, §7.2)
    '1.5x heavier on grip 0.7x, biased IMU, bad fixes': Case(plant=HEAVY_SLIPPERY, sensors={**BIASED, **BAD_FIXES}),
    '1.5x heavier on grip 0.7x, AMCL-like fixes': Case(plant=HEAVY_SLIPPERY, sensors={**BIASED, **AMCL_LIKE}),
    '1.5x heavier on grip 0.7x, no fixes': Case(plant=HEAVY_SLIPPERY, sensors=NO_FIXES),
    '2x heavier on grip 0.5x, biased IMU, bad fixes': Case(plant=dict(mass_scale=2.0, inertia_scale=2.0, grip_scale=0.5),
                                                           sensors={**BIASED, **BAD_FIXES}),
    '0.5x lighter on grip 2x, biased IMU, no fixes': Case(plant=dict(mass_scale=0.5, inertia_scale=0.5, grip_scale=2.0),
                                                          sensors={**BIASED, **NO_FIXES}),
    'no standstill, biased IMU, accelerometer bias, no fixes': Case(sensors={**BIASED, 'accel_bias_std_m_s2': 0.3, **NO_FIXES},
                                                                    start_delay_s=0.0),
    'no standstill, gyro scale +2 %, biased IMU, no fixes': Case(sensors={**BIASED, 'gyro_scale_error': 0.02, **NO_FIXES},
                                                                 start_delay_s=0.0),
    'IMU 50 Hz lagging 20 ms, biased, bad fixes': Case(sensors={**BIASED, **BAD_FIXES}, imu=ImuDelivery(rate_hz=50.0, lag_s=0.02)),
    'radius +1 %, 1.5x heavier on grip 0.7x, biased, bad fixes': Case(plant=HEAVY_SLIPPERY,
                                                                     sensors=dict(radius_error=0.01, **BIASED, **BAD_FIXES)),
    # the odometry
    'wheel rate noise 5x (twist covariance 25x)': Case(sensors=dict(wheel_rate_noise_rad_s=0.1)),
    'encoder ticks 4x coarser': Case(encoder_ticks_scale=0.25),
    'odometry and control at 100 Hz': Case(control_period_s=0.01),
    'odometry and control at 50 Hz': Case(control_period_s=0.02),
}


def run_case(case: Case, trajectory: str, duration_s: float, seed: int = 11, estimator: dict | None = None) -> dict:
    """The loop under one case; its figures over the second half (true errors)."""
    robot = load_robot_params()
    if case.encoder_ticks_scale != 1.0:
        robot = replace(robot, encoder_ticks_per_rev=round(robot.encoder_ticks_per_rev * case.encoder_ticks_scale))
    config = RobotSensorConfig(**case.sensors)
    if case.fixes_stop_half_way:
        config = replace(config, fix_stop_s=case.start_delay_s + duration_s / 2)
    if case.fixes_offset_m:
        config = replace(config, fix_offset_x_m=case.fixes_offset_m[0], fix_offset_y_m=case.fixes_offset_m[1],
                         fix_offset_start_s=case.start_delay_s + duration_s / 3, fix_offset_duration_s=duration_s / 3)
    if case.fixes_freeze:
        config = replace(config, fix_freeze_start_s=case.start_delay_s + duration_s / 2, fix_freeze_duration_s=duration_s / 6)
    scenario = replace(scenario_by_name('friction'), name='case', **case.plant) if case.plant else scenario_by_name('friction')
    path = make_trajectory(trajectory) if trajectory in WAYPOINT_PATHS else make_trajectory(trajectory, duration_s=duration_s)
    duration_s = path.duration_s
    points = discretise(path, 100)
    trace, counters = [], []
    started = time.process_time()
    run = simulate_closed_loop(robot, ControllerConfig(), points, scenario, duration_s, seed=seed,
                               control_period_s=case.control_period_s, initial_pose=START_POSES[trajectory],
                               sensors='robot', robot_sensors=config, start_delay_s=case.start_delay_s,
                               trace=trace, imu_delivery=case.imu, counters=counters, imu_fault=case.imu_fault,
                               estimator=EstimatorConfig(**{'fix_hold_s': lockstep_fix_hold_s(config, case.control_period_s),
                                                            **estimator}) if estimator else None)
    cpu = time.process_time() - started
    window = (duration_s / 2, duration_s)
    metrics = compute_metrics(run, window)
    rows = np.array(trace)
    col = {f: i for i, f in enumerate(TRACE_FIELDS)}
    steady = rows[(rows[:, col['t']] >= window[0]) & (rows[:, col['t']] <= window[1])]
    error = np.hypot(steady[:, col['est_x']] - steady[:, col['x']], steady[:, col['est_y']] - steady[:, col['y']])
    eta = steady[:, col['est_lateral_speed']] - steady[:, col['lateral_speed']]
    end = counters[-1][1]
    last_quarter = next(c for t, c in counters if t >= duration_s * 0.75)
    fixes_still_come = config.fix_rate_hz > 0 and (not config.fix_stop_s or config.fix_stop_s > case.start_delay_s + duration_s)
    result = {'max_e_x': metrics.max_e_x_m, 'max_e_y': metrics.max_e_y_m,
              'est_rms': float(np.sqrt(np.mean(error ** 2))), 'est_max': float(error.max()),
              'eta_rms': float(np.sqrt(np.mean(eta ** 2))),
              'finite': bool(np.isfinite(rows[:, col['est_x']:col['var_lateral_speed'] + 1]).all()),
              'counters': end, 'cpu_s': cpu,
              'scales_released_s': next((t for t, c in counters if c['scale_releases']), None),
              'fixes_lost': fixes_still_come and end['fixes_accepted'] == last_quarter['fixes_accepted']}
    result['failed'] = [why for why, bad in (('NON-FINITE', not result['finite']),
                                             ('LOST THE PATH', max(metrics.max_e_x_m, metrics.max_e_y_m) > LOST_PATH_M),
                                             ('NO FIXES ACCEPTED', result['fixes_lost'])) if bad]
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='seconds of reference (window: second half)')
    parser.add_argument('--trajectory', choices=sorted(START_POSES), default='circle')
    parser.add_argument('--seed', type=int, default=11)
    parser.add_argument('--only', nargs='*', default=[], help='cases whose name contains one of these')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='an estimator.* value for every case, e.g. distance_scale_std=0.03 (repeatable)')
    args = parser.parse_args()
    overrides = estimator_overrides(args.set)
    window = (args.duration / 2, args.duration)
    print(f'load average {", ".join(f"{v:.1f}" for v in os.getloadavg())}; friction {args.trajectory}, seed {args.seed}, '
          + (f'estimator {overrides}, ' if overrides else '') +
          f'{args.duration:g} s, window {window[0]:g}-{window[1]:g} s (room, corridor: their own duration, its second half); true errors [mm], eta_dot [mm/s]; '
          'fixes accepted / gated (refused, late), lateral accelerometer samples gated')
    print(f'{"case":58s} {"max|e_x| / |e_y|":>17s} {"est RMS / max":>15s} {"eta RMS":>7s} {"fixes acc/gated":>15s} '
          f'{"acc gated":>9s} {"CPU s":>5s}')
    failures = 0
    for name, case in CASES.items():
        if args.only and not any(o in name for o in args.only):
            continue
        r = run_case(case, args.trajectory, args.duration, args.seed, overrides)
        c = r['counters']
        extra = ''.join(f' {label} {c[key]}' for label, key in (('refused', 'fixes_refused'), ('late', 'fixes_late'), ('frozen', 'fixes_frozen'),
                                                                 ('recoveries', 'fix_recoveries'), ('IMU refused', 'imu_disagreed'), ('IMU stale', 'imu_stale'), ('accel lagging', 'accel_lagging'), ('accel failed', 'accel_failed'),
                                                                 ('resets', 'resets')) if c[key])
        if r['scales_released_s'] is not None:
            extra += f' scales released at {r["scales_released_s"]:.0f} s'
        elif c['scale_statistic_peak']:
            extra += f' scale score peak {c["scale_statistic_peak"]:.1f}'
        failures += bool(r['failed'])
        print(f'{name:58s} {1e3 * r["max_e_x"]:7.2f} / {1e3 * r["max_e_y"]:7.2f} '
              f'{1e3 * r["est_rms"]:6.2f} / {1e3 * r["est_max"]:6.2f} {1e3 * r["eta_rms"]:7.2f} '
              f'{c["fixes_accepted"]:7d} / {c["fixes_gated"]:5d} {c["accel_gated"]:9d} {r["cpu_s"]:5.1f}{extra}'
              + ''.join(f'  {why}' for why in r['failed']), flush=True)
    print(f'{failures} case(s) failed; load average {", ".join(f"{v:.1f}" for v in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
