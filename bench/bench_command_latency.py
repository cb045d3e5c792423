"""The loop's latencies measured on a recorded real-time run with ground truth (`wmr analyze`'s reader):
how long after its step a command acts on the plant, and how much older than their stamps the
estimate's values are. From these the controller's `command_latency_s` is chosen (docs/controllers.md §16).

* command → acting: the truth's forward speed over each of its intervals, Δv_i, is fitted by least squares
  to a·∫ S(t − L) dt + b·Δt + c·v_i·Δt (S = τ_left + τ_right as commanded, each command held from its
  step's stamp + L to the next one's; b, c: friction), for L on a 0.25 ms grid; the L of the smallest
  residual is the latency from the step (the command's stamp) to the torque acting on the wheels;
* estimate → truth: the estimate's forward speed against the truth's shifted by d (RMS of the difference
  over d): the d of the smallest is how much older than its stamp the estimate's speed is;
* the age by stamp: each command's stamp less the newest estimate stamp before it (a lower bound of the
  age the controller saw: it may not have received that one yet);
* IMU → truth (when the bag has `imu/data`): the gyro's z rate, less its mean difference from the truth
  (the bias), against the truth's yaw rate shifted by d, over the whole run: the d of the smallest RMS is
  how much older than their stamps the IMU's values are (docs/estimation.md §6.1; the yaw rate must vary:
  the start from rest, the capture from the circle's centre).

    .venv/bin/python bench/bench_command_latency.py BAG [BAG ...] [--window 10 30]
"""
from __future__ import annotations

import argparse

import numpy as np

from wmr_bringup.bag_analysis import analyze_bag
from wmr_bringup.bag_inspection import scan_bag
from wmr_common.cdr_messages import imu_from_cdr, odometry_from_cdr

NS_PER_S = 1e9
LAGS_S = np.arange(0.0, 0.040001, 0.00025)
IMU_LAGS_S = np.arange(-0.010, 0.020001, 0.00025)   # an IMU may also be stamped late
MAX_TRUTH_GAP_S = 0.02   # IMU samples against a longer gap in the truth are left out (4 of its 200 Hz periods)


def command_latency_s(step_s: np.ndarray, torque_sum_nm: np.ndarray, truth_s: np.ndarray, truth_v: np.ndarray,
                      lags_s=LAGS_S) -> tuple[float, np.ndarray]:
    """(the best L [s], the residual RMS per lag) of the fit above; step_s, truth_s on one clock."""
    # ∫ S over [t_0, τ] is exact by linear interpolation of its values at the steps (S is held between them)
    cumulative = np.concatenate([[0.0], np.cumsum(torque_sum_nm[:-1] * np.diff(step_s))])
    dt = np.diff(truth_s)
    dv = np.diff(truth_v)
    inside = (truth_s[:-1] - lags_s.max() >= step_s[0]) & (truth_s[1:] <= step_s[-1])
    residuals = []
    for lag in lags_s:
        impulse = np.interp(truth_s[1:] - lag, step_s, cumulative) - np.interp(truth_s[:-1] - lag, step_s, cumulative)
        design = np.column_stack([impulse, dt, truth_v[:-1] * dt])[inside]
        coefficients, *_ = np.linalg.lstsq(design, dv[inside], rcond=None)
        residuals.append(np.sqrt(np.mean((design @ coefficients - dv[inside]) ** 2)))
    residuals = np.array(residuals)
    return float(lags_s[np.argmin(residuals)]), residuals


def estimate_lag_s(estimate_s, estimate_v, truth_s, truth_v, lags_s=LAGS_S, bias: bool = False) -> float:
    """The shift d of the smallest RMS of estimate_v(t) − truth_v(t − d) (less its mean with `bias`)."""
    inside = (estimate_s - lags_s.max() >= truth_s[0]) & (estimate_s - lags_s.min() <= truth_s[-1])
    rms = []
    for lag in lags_s:
        difference = estimate_v[inside] - np.interp(estimate_s[inside] - lag, truth_s, truth_v)
        rms.append(np.std(difference) if bias else np.sqrt(np.mean(difference ** 2)))
    return float(lags_s[int(np.argmin(rms))])


def imu_lag_s(bag: str) -> float | None:
    """How much older than its stamp the gyro's z rate on `imu/data` is against `ground_truth/odom`'s yaw rate
    (None: the bag lacks either), on IMU_LAGS_S."""
    imu, truth = [], []

    def on_message(channel, message) -> None:
        if channel.topic.endswith('imu/data'):
            sample = imu_from_cdr(message.data)
            imu.append((sample.stamp_ns, sample.gyro_z))
        else:
            state = odometry_from_cdr(message.data)
            truth.append((state.stamp_ns, state.angular_z))

    scan_bag(bag, None, on_message, wanted=lambda channel: channel.topic.endswith(('imu/data', 'ground_truth/odom')))
    if not imu or not truth:
        return None
    (imu_ns, gyro), (truth_ns, rate) = np.array(sorted(imu), dtype=float).T, np.array(sorted(truth), dtype=float).T
    imu_s, truth_s = (imu_ns - truth_ns[0]) / NS_PER_S, (truth_ns - truth_ns[0]) / NS_PER_S
    # a gap in the truth (mock_board's loop stalled) interpolated across a swing of the yaw rate is no lag
    keep = np.ones(len(imu_s), dtype=bool)
    for gap in np.flatnonzero(np.diff(truth_s) > MAX_TRUTH_GAP_S):
        keep &= ~((imu_s >= truth_s[gap] + IMU_LAGS_S.min()) & (imu_s <= truth_s[gap + 1] + IMU_LAGS_S.max()))
    return estimate_lag_s(imu_s[keep], gyro[keep], truth_s, rate, IMU_LAGS_S, bias=True)


def measure(bag: str, window: tuple[float, float]) -> str:
    analysis = analyze_bag(bag, window)
    run, start_s = analysis.run, analysis.start_ns / NS_PER_S
    keep = (run.t >= window[0]) & (run.t <= window[1])
    step_s = run.t[keep]
    torque = (run.torque_left + run.torque_right)[keep]
    truth = sorted(analysis.truth_rows.items())
    truth_s = np.array([stamp / NS_PER_S - start_s for stamp, _ in truth])
    truth_v = np.array([row[3] for _, row in truth])
    latency, residuals = command_latency_s(step_s, torque, truth_s, truth_v)
    estimates = sorted(analysis.estimate_rows.items())
    estimate_s = np.array([stamp / NS_PER_S - start_s for stamp, _ in estimates])
    estimate_v = np.array([row[3] for _, row in estimates])
    lag = estimate_lag_s(estimate_s, estimate_v, truth_s, truth_v)
    newest = np.searchsorted(estimate_s, step_s, side='right') - 1
    ages = (step_s - estimate_s[np.clip(newest, 0, None)])[newest >= 0] * 1e3
    steps = np.diff(run.torque_left[keep])
    imu_lag = imu_lag_s(bag)
    return (f'{bag}: command → acting {latency * 1e3:.2f} ms (residual {residuals.min():.2e} against '
            f'{residuals[0]:.2e} at 0 ms), estimate speed {lag * 1e3:.2f} ms older than its stamp, age by stamp '
            f'median {np.median(ages):.1f} ms (p10 {np.percentile(ages, 10):.1f}, p90 {np.percentile(ages, 90):.1f}); '
            f'torque step-to-step RMS {np.sqrt(np.mean(steps * steps)):.3f} N m'
            + (f'; IMU gyro z {imu_lag * 1e3:.2f} ms older than its stamp' if imu_lag is not None else ''))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('bags', nargs='+')
    parser.add_argument('--window', type=float, nargs=2, default=(10.0, 30.0), help='s of the run scored')
    args = parser.parse_args()
    for bag in args.bags:
        print(measure(bag, tuple(args.window)), flush=True)


if __name__ == '__main__':
    main()
