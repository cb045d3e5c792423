"""The replay budget for late fixes (docs/estimation.md §3.4): the estimator's CPU per second of stamp time.

Records the open-loop plant (1 s at rest, then a turn; the robot's sensors, 200 Hz odometry and IMU) once,
then feeds the same inputs to fresh estimators, each fix delivered `late` seconds after its stamp (as the
node gets it: `add_fix` when it arrives, the step after it releases it), for each case and configuration,
alternated over --rounds in one run so that the machine's load falls on all alike. Prints per case the
thread CPU time per second of stamp time (ms/s: ‰ of one core), its ratio to the same inputs without
fixes and to the unlimited budget, the events replayed per second, fixes deferred / late, and how far the
final estimate is from the unlimited budget's (the fixes still waiting when the run ends; the deferred
ones released before are applied at their stamps, exactly: test_estimation.py).
It also prints the cost of one replayed event (from the 200 Hz case without a budget), the figure the
default budget is chosen from, and the wait a deferral costs.

    .venv/bin/python bench/bench_replay_budget.py [--seconds 6] [--rounds 3]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wmr_control.estimation.config import EstimatorConfig  # noqa: E402
from wmr_control.estimation.filter import StateEstimator  # noqa: E402
from wmr_control.model import load_robot_params  # noqa: E402
from wmr_sim_stub.plant import Simulator, scenario_by_name  # noqa: E402
from wmr_sim_stub.sensors import RobotSensorConfig, RobotSensors  # noqa: E402

ROBOT = load_robot_params()
PERIOD = 0.005
UNLIMITED = 1e9    # max_replay_steps_per_s that no run reaches

# name: (fix rate Hz, delivered this late s, estimator.* overrides)
CASES = {
    'no fixes': (0.0, 0.0, {}),
    '10 Hz, 0.08 s late (the simulator\'s default)': (10.0, 0.08, {}),
    '10 Hz, 0.9 s late': (10.0, 0.9, {}),
    '10 Hz, 1.5 s late, history_s 2': (10.0, 1.5, {'history_s': 2.0}),
    '10 Hz, 0.08 s late, history_s 2': (10.0, 0.08, {'history_s': 2.0}),
    '200 Hz, 0.5 s late': (200.0, 0.5, {}),
    '1 kHz, 0.5 s late': (1000.0, 0.5, {}),
}


def record(rate_hz: float, seconds: float) -> list:
    """The plant's sensor readings: per step (t, odometry, IMU, [(stamp, fix)])."""
    sim = Simulator(ROBOT, scenario_by_name('nominal'), seed=0, control_period_s=PERIOD)
    model = RobotSensors(ROBOT, RobotSensorConfig(fix_rate_hz=min(rate_hz, 200.0), fix_latency_s=0.0), 0, (0.0, 0.0, 0.0))
    steps = []
    for _ in range(round(seconds / PERIOD)):
        odom, imu, fixes = model.read(sim)
        stamped = []
        for fix in fixes:     # above the odometry rate: the extra fixes between two steps, the same pose
            per_step = max(1, round(rate_hz * PERIOD))
            stamped += [(fix.stamp_s - i * PERIOD / per_step, fix.estimator_input()) for i in range(per_step)]
        steps.append((sim.t, odom, imu.estimator_input(), stamped))
        sim.step(*((0.0, 0.0) if sim.t < 1.0 else (0.3 + 0.05 * math.sin(sim.t), 0.45)))
    return steps


def feed(steps: list, late_s: float, config: EstimatorConfig) -> tuple[float, StateEstimator]:
    """The inputs through a fresh estimator; returns its thread CPU time and the estimator."""
    est = StateEstimator(ROBOT, config)
    queued = []
    start = time.thread_time()
    for t, odom, imu, fixes in steps:
        queued += fixes
        arrived = [q for q in queued if q[0] + late_s <= t + 1e-9]
        if arrived:
            queued = [q for q in queued if q[0] + late_s > t + 1e-9]
            for stamp, fix in arrived:
                est.add_fix(stamp, fix)
        est.step(t, odom, imu)
    return time.thread_time() - start, est


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=6.0, help='stamp time of each run')
    parser.add_argument('--rounds', type=int, default=3)
    args = parser.parse_args()
    default = EstimatorConfig()
    budgets = {'budget': default.max_replay_steps_per_s, 'unlimited': UNLIMITED}
    recorded = {rate: record(rate, args.seconds) for rate in {rate for rate, _, _ in CASES.values()}}
    cpu = {(name, label): [] for name in CASES for label in budgets}
    last = {}
    print(f'load average {" ".join(f"{v:.1f}" for v in os.getloadavg())}; {args.seconds:g} s of stamp time per run, '
          f'{args.rounds} rounds alternated; budget {default.max_replay_steps_per_s:g} events/s')
    for _ in range(args.rounds):
        for name, (rate, late, overrides) in CASES.items():
            for label, budget in budgets.items():
                config = replace(default, max_replay_steps_per_s=budget, **overrides)
                seconds, est = feed(recorded[rate], late, config)
                cpu[name, label].append(seconds)
                last[name, label] = est
    stamp_s = args.seconds
    base = statistics.median(cpu['no fixes', 'budget']) / stamp_s
    print(f'{"case":48s} {"budget":>9s} {"CPU ms/s":>9s} {"/no fix":>8s} {"/unlim.":>8s} {"replayed/s":>10s} '
          f'{"deferred":>8s} {"late":>5s} {"|Δ| to unlim. m":>15s}')
    for name in CASES:
        for label in budgets:
            est, unlimited = last[name, label], last[name, 'unlimited']
            per_s = statistics.median(cpu[name, label]) / stamp_s
            ratio = per_s / (statistics.median(cpu[name, 'unlimited']) / stamp_s)
            e, u = est.last_estimate, unlimited.last_estimate
            c = est.counters
            print(f'{name:48s} {label:>9s} {1e3 * per_s:9.1f} {per_s / base:8.2f} {ratio:8.2f} '
                  f'{c.replayed_steps / stamp_s:10.0f} {c.fixes_deferred:8d} {c.fixes_late:5d} '
                  f'{math.hypot(e.x_m - u.x_m, e.y_m - u.y_m):15.2e}')
    name = '200 Hz, 0.5 s late'
    extra = statistics.median(cpu[name, 'unlimited']) - statistics.median(cpu['no fixes', 'unlimited'])
    events = last[name, 'unlimited'].counters.replayed_steps
    per_event = extra / events
    print(f'one replayed event: {1e6 * per_event:.1f} µs (the 200 Hz case without a budget: {extra:.2f} s over '
          f'{events} events); the budget\'s worth: {default.max_replay_steps_per_s * per_event:.1%} of this core, '
          f'×3-5 on a Jetson Nano (docs/controllers.md §13)')
    print(f'load average {" ".join(f"{v:.1f}" for v in os.getloadavg())}')


if __name__ == '__main__':
    main()
