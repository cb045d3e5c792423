"""Issue 11's figures: tracking and estimation accuracy on the robot's own sensors, and the filter's cost.

The offline closed loop (wmr_bringup/offline.py, proven equal to the lockstep graph) with
`sensors='robot'`: the simulator senses like the robot (encoders, HWT901B IMU, 10 Hz late fixes with
outliers) and the state estimator feeds the controller. AFNNDSC, robust gains, 200 Hz, 1 s at rest
before the reference starts (standstill calibration); errors are TRUE errors (ground truth) over the
steady window (second half). Prints, per case and seed: the controller's max |e_x| / |e_y|, the
estimator's position RMS / max and η̇ RMS, the filter's NEES over the fixes' (x, y, θ), and the
estimator step (median, p90; a step with a late fix includes its replay) against the controller step
of the same run (the ratio is the figure to compare: the machine's speed varies 2-3x with its load);
then the whole run's early part: the estimator's position RMS / max over the start transient (0-4 s
of the reference) and the first half, and the controller's true max error from 10 s to the second
half (before 10 s the robot approaches the path from its start pose: that is not tracking).

    .venv/bin/python bench/bench_estimator.py [--seeds 3] [--quick] [--only lemniscate] [--set NAME=VALUE] [--table]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_bringup.metrics import compute_metrics  # noqa: E402
from wmr_bringup.offline import TRACE_FIELDS, simulate_closed_loop  # noqa: E402
from wmr_control.estimation.config import EstimatorConfig  # noqa: E402
from wmr_control.model import load_robot_params  # noqa: E402
from wmr_control.tracking import ControllerConfig  # noqa: E402
from wmr_control.trajectories import discretise, make_trajectory  # noqa: E402
from wmr_sim_stub.plant import Scenario, scenario_by_name  # noqa: E402
from wmr_sim_stub.sensors import IMU_FAULTS, RobotSensorConfig, lockstep_fix_hold_s  # noqa: E402

CASES = [  # (trajectory, scenario, start pose, fixes)
    ('circle', 'friction', (0.0, 0.0, 0.0), True),
    ('circle', 'friction', (0.0, 0.0, 0.0), False),
    ('circle', 'mismatch', (0.0, 0.0, 0.0), True),
    ('circle', 'mismatch', (0.0, 0.0, 0.0), False),
    ('circle', 'grip_x0.7', (0.0, 0.0, 0.0), True),
    ('circle', 'grip_x0.7', (0.0, 0.0, 0.0), False),
    ('circle', 'grip_x1.3', (0.0, 0.0, 0.0), True),
    ('circle', 'grip_x1.3', (0.0, 0.0, 0.0), False),
    ('lemniscate', 'friction', (0.0, -0.5, 0.0), True),
    ('lemniscate', 'friction', (0.0, -0.5, 0.0), False),
]
TYRE_SCENARIOS = {s.name: s for s in (   # other tyres than the model's: μ and C_α scaled, nominal friction
    Scenario('grip_x0.7', grip_scale=0.7), Scenario('grip_x1.3', grip_scale=1.3))}
COLUMNS = {name: i for i, name in enumerate(TRACE_FIELDS)}
START_S = 4.0     # the start transient (full torque from the rest pose, the tyres slipping hardest): its own figure
SETTLED_S = 10.0  # the controller's early figure starts here (a --quick run's: at a quarter): the approach is over (4-7 s)


def estimator_overrides(items: list[str]) -> dict:
    """`--set NAME=VALUE` items as EstimatorConfig keyword values (an int where the value is whole digits, a
    string where it is no number, e.g. odometry_scales=off)."""
    def value(text: str):
        if text.isdigit():
            return int(text)
        try:
            return float(text)
        except ValueError:
            return text
    return {name: value(text) for name, text in (item.split('=', 1) for item in items)}


def simulate_case(trajectory: str, scenario: str, start, fixes: bool, seed: int, duration_s: float | None,
                  sensors: RobotSensorConfig | None = None, imu: bool = True, estimator: dict | None = None,
                  imu_fault: str = ''):
    """One closed-loop run of a case: (Run, the TRACE_FIELDS rows as an array, the step timings, the
    steady window (second half) [s])."""
    robot = load_robot_params()
    reference = make_trajectory(trajectory) if duration_s is None else make_trajectory(trajectory, duration_s=duration_s)
    duration = reference.duration_s
    trace, timings = [], {}
    sensors = sensors or RobotSensorConfig(fix_rate_hz=10.0 if fixes else 0.0)
    config = EstimatorConfig(fix_hold_s=lockstep_fix_hold_s(sensors, 0.005), **(estimator or {}))
    run = simulate_closed_loop(robot, ControllerConfig(algorithm='afnndsc'), discretise(reference, 200),
                               TYRE_SCENARIOS.get(scenario) or scenario_by_name(scenario), duration, seed=seed, initial_pose=start, sensors='robot',
                               robot_sensors=sensors, estimator=config, start_delay_s=1.0, trace=trace,
                               timings=timings, estimator_imu=imu, imu_fault=imu_fault)
    return run, np.array(trace), timings, (duration / 2, duration)


def run_case(trajectory: str, scenario: str, start, fixes: bool, seed: int, duration_s: float | None,
             sensors: RobotSensorConfig | None = None, imu: bool = True, estimator: dict | None = None,
             imu_fault: str = ''):
    run, tr, timings, window = simulate_case(trajectory, scenario, start, fixes, seed, duration_s, sensors, imu,
                                             estimator, imu_fault)
    metrics = compute_metrics(run, window)
    settled = compute_metrics(run, (min(SETTLED_S, window[0] / 2), window[0]))   # the approach is not tracking
    c = COLUMNS
    t = tr[:, c['t']]
    inside = (t >= window[0]) & (t <= window[1])
    ex, ey = tr[:, c['est_x']] - tr[:, c['x']], tr[:, c['est_y']] - tr[:, c['y']]
    start, early = (t >= 0.0) & (t <= START_S), (t >= 0.0) & (t < window[0])
    eth = np.remainder(tr[:, c['est_yaw']] - tr[:, c['yaw']] + np.pi, 2 * np.pi) - np.pi
    position = np.hypot(ex, ey)[inside]
    lateral = (tr[:, c['est_lateral_speed']] - tr[:, c['lateral_speed']])[inside]
    nees = (ex ** 2 / tr[:, c['var_x']] + ey ** 2 / tr[:, c['var_y']] + eth ** 2 / tr[:, c['var_yaw']])[inside]
    return {'max_e_x': metrics.max_e_x_m, 'max_e_y': metrics.max_e_y_m,
            'est_rms': float(np.sqrt(np.mean(position ** 2))), 'est_max': float(position.max()),
            'eta_rms': float(np.sqrt(np.mean(lateral ** 2))), 'nees': float(np.mean(nees)),
            'start_rms': float(np.sqrt(np.mean(np.hypot(ex, ey)[start] ** 2))), 'start_max': float(np.hypot(ex, ey)[start].max()),
            'early_rms': float(np.sqrt(np.mean(np.hypot(ex, ey)[early] ** 2))), 'early_max': float(np.hypot(ex, ey)[early].max()),
            'early_track_max': max(settled.max_e_x_m, settled.max_e_y_m),
            'estimator_us': statistics.median(timings['estimator']) * 1e6,
            'estimator_p90_us': statistics.quantiles(timings['estimator'], n=10)[-1] * 1e6,
            'controller_us': statistics.median(timings['controller']) * 1e6}


PERFECT_IMU = dict(gyro_noise_rad_s=0.0, gyro_bias_std_rad_s=0.0, gyro_bias_walk_rad_s_per_sqrt_s=0.0,
                   accel_noise_m_s2=0.0, accel_bias_std_m_s2=0.0, mount_roll_rad=0.0, mount_pitch_rad=0.0,
                   attitude_noise_rad=0.0, quantise=False)
TABLE = [  # issue 11's table, each row with the estimator in place of the controller's raw inputs
    ('encoders only (state_estimator without IMU), no fixes', dict(fix_rate_hz=0.0), False),
    ('encoders + perfect IMU, no fixes', dict(fix_rate_hz=0.0, **PERFECT_IMU), True),
    ('encoders + perfect IMU mounted 1° tilted, no fixes', dict(fix_rate_hz=0.0, **{**PERFECT_IMU, 'mount_roll_rad': 0.01745}), True),
    ('encoders + HWT901B (bias, noise, 1° tilt), no fixes', dict(fix_rate_hz=0.0), True),
    ('encoders + HWT901B + 10 Hz fixes', dict(), True),
]


def table(seeds: int) -> None:
    print('friction circle, AFNNDSC, 30-60 s, true max |e_x| / |e_y| (mean over seeds 11..)')
    for label, sensors, imu in TABLE:
        rows = [run_case('circle', 'friction', (0.0, 0.0, 0.0), True, 11 + k, None, RobotSensorConfig(**sensors), imu)
                for k in range(seeds)]
        print(f'| {label} | {np.mean([r["max_e_x"] for r in rows]) * 1e3:.1f} / '
              f'{np.mean([r["max_e_y"] for r in rows]) * 1e3:.1f} mm | est RMS {np.mean([r["est_rms"] for r in rows]) * 1e3:.1f} mm, '
              f'η̇ RMS {np.mean([r["eta_rms"] for r in rows]) * 1e3:.2f} mm/s |', flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seeds', type=int, default=3, help='seeds per case (the disturbance seeds 11/33 + k)')
    parser.add_argument('--quick', action='store_true', help='20 s runs instead of the trajectories\' own')
    parser.add_argument('--table', action='store_true', help="issue 11's table of sensor sets instead of the cases")
    parser.add_argument('--only', default='', help='run only the cases whose label contains this (e.g. "lemniscate")')
    parser.add_argument('--imu-fault', choices=IMU_FAULTS, default='',
                        help='a broken IMU in every run (docs/estimation.md §3.12: the IMU check)')
    parser.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                        help='an estimator.* value for these runs, e.g. force_scale_per_s=3e-3 (repeatable)')
    args = parser.parse_args()
    if args.table:
        table(args.seeds)
        return
    overrides = estimator_overrides(args.set)
    print('AFNNDSC, robust gains, 200 Hz, robot sensors; true errors over the second half of each run'
          + (f'; estimator {overrides}' if overrides else '') + (f'; IMU {args.imu_fault}' if args.imu_fault else ''))
    print(f'{"case":34} {"seed":>4} {"max|e_x|":>9} {"max|e_y|":>9} {"est RMS":>8} {"est max":>8} {"η̇ RMS":>7} '
          f'{"NEES(3)":>7} {"est µs p50/p90":>14} {"ctl µs":>7} {"est/ctl":>7}  '
          f'{"est 0-4 s":>13} {"est 1st half":>13} {"max 10 s-":>9}')
    print(f'{"":34} (whole run: est 0-4 s and est 1st half are the estimator\'s position RMS / max [mm] from the '
          f'reference\'s start; max 10 s- the controller\'s true max error [mm] from 10 s to the second half, after the approach)')
    started = time.monotonic()
    for trajectory, scenario, start, fixes in CASES:
        label = f'{trajectory} {scenario} {"10 Hz fixes" if fixes else "no fixes"}'
        if args.only not in label:
            continue
        base = 33 if trajectory == 'lemniscate' else 11
        rows = []
        for k in range(args.seeds):
            r = run_case(trajectory, scenario, start, fixes, base + k, 20.0 if args.quick else None,
                         estimator=overrides, imu_fault=args.imu_fault)
            rows.append(r)
            print(f'{label:34} {base + k:4d} {r["max_e_x"] * 1e3:7.2f}mm {r["max_e_y"] * 1e3:7.2f}mm '
                  f'{r["est_rms"] * 1e3:6.2f}mm {r["est_max"] * 1e3:6.2f}mm {r["eta_rms"] * 1e3:7.2f} '
                  f'{r["nees"]:7.2f} {r["estimator_us"]:6.0f} / {r["estimator_p90_us"]:5.0f} {r["controller_us"]:7.0f} '
                  f'{r["estimator_us"] / r["controller_us"]:6.2f}x  '
                  f'{r["start_rms"] * 1e3:5.1f} / {r["start_max"] * 1e3:5.1f} {r["early_rms"] * 1e3:5.1f} / {r["early_max"] * 1e3:5.1f} '
                  f'{r["early_track_max"] * 1e3:9.2f}', flush=True)
        worst = max(max(r['max_e_x'], r['max_e_y']) for r in rows)
        print(f'{"":34} worst max error {worst * 1e3:.2f} mm, mean est RMS '
              f'{np.mean([r["est_rms"] for r in rows]) * 1e3:.2f} mm, mean η̇ RMS {np.mean([r["eta_rms"] for r in rows]) * 1e3:.2f} mm/s, '
              f'estimator step median {np.median([r["estimator_us"] for r in rows]):.0f} µs '
              f'(p90 {np.median([r["estimator_p90_us"] for r in rows]):.0f} µs), '
              f'{np.median([r["estimator_us"] / r["controller_us"] for r in rows]):.2f}x the controller\'s')
    print(f'({time.monotonic() - started:.0f} s)')


if __name__ == '__main__':
    main()
