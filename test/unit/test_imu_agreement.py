"""ImuAgreement's window-wide shortcut decides as the cell walk it short-cuts (docs/estimation.md §3.12).

The shortcut: a gyro inside [max ω − T, min ω + T] over the whole window, T = ε + f · max(min ω, −max ω, 0),
agrees in every cell, so no cell is walked. `CellWalk` below is the check as §3.12 states it, walked for
every sample over the full history: per lag cell [L_j, L_(j+1)] the band of the wheels' ω held over
[t − L_(j+1), t − L_j], widened by ε + f · max|ω| of the cell; the shares, the lag estimate (ties: the
shortest lag) and the refusal hysteresis. Both are fed the same steps, consistent (a gyro that follows the
wheels at some lag, with bias and noise) and inconsistent (frozen, sign-flipped, scaled, random), and
must agree bit for bit at every step; each run also shows that both branches of ImuAgreement were taken.
"""
from __future__ import annotations

import dataclasses
import math
import random
from bisect import bisect_right

from hypothesis import given, settings
from hypothesis import strategies as st

from wmr_control.estimation.config import EstimatorConfig
from wmr_control.estimation.imu_check import IMU_CHECK_ACCEPT, IMU_CHECK_LAGS, IMU_CHECK_REFUSE, ImuAgreement


class CellWalk:
    """The check of §3.12 with no shortcut and no trimming: every cell walked over the whole history."""

    def __init__(self, config: EstimatorConfig) -> None:
        window = config.imu_check_window_s
        self.lags = [window * j / (IMU_CHECK_LAGS - 1) for j in range(IMU_CHECK_LAGS)]   # L_0 = 0 .. L_10 = W
        self.eps, self.fraction, self.time_s = config.imu_check_rad_s, config.imu_check_fraction, config.imu_check_time_s
        self.times: list[float] = []
        self.omegas: list[float] = []
        self.shares = [0.0] * (IMU_CHECK_LAGS - 1)
        self.last_t = None
        self.rest_sum, self.rest_n, self.offset = 0.0, 0, 0.0
        self.share, self.disagrees = 0.0, False

    def held_at(self, s: float) -> int:
        """The index of the wheels' sample held at time s (stamped at s or before; 1 ns of rounding allowed)."""
        return max(bisect_right(self.times, s + 1e-9) - 1, 0)

    def update(self, t, wheel_omega, gyro_z, at_rest, rest_started) -> bool:
        self.times.append(t)
        self.omegas.append(float(wheel_omega))
        if gyro_z is None:
            return True
        if rest_started:
            self.rest_sum, self.rest_n = 0.0, 0
        if at_rest:
            self.rest_sum += gyro_z - self.omegas[-1]
            self.rest_n += 1
            self.offset = self.rest_sum / self.rest_n
        gyro = gyro_z - self.offset
        weight = 1.0 if self.last_t is None else min(1.0, (t - self.last_t) / self.time_s)
        self.last_t = t
        best, usable = math.inf, False
        for j in range(IMU_CHECK_LAGS - 1):
            cell = self.omegas[self.held_at(t - self.lags[j + 1]):self.held_at(t - self.lags[j]) + 1]
            low, high = min(cell), max(cell)
            tolerance = self.eps + self.fraction * max(high, -low)
            disagreeing = gyro < low - tolerance or gyro > high + tolerance
            self.shares[j] += weight * (disagreeing - self.shares[j])
            if self.shares[j] < best:
                best, usable = self.shares[j], not disagreeing
        self.share = best
        if best > IMU_CHECK_REFUSE:
            self.disagrees = True
        elif best < IMU_CHECK_ACCEPT:
            self.disagrees = False
        return usable and not self.disagrees


def took_the_shortcut(agreement: ImuAgreement, config: EstimatorConfig, t: float, gyro: float) -> bool:
    """Whether ImuAgreement's window-wide test held for this sample (its window as kept after the update)."""
    omegas = agreement._omegas
    low, high = min(omegas), max(omegas)
    tolerance = config.imu_check_rad_s + config.imu_check_fraction * max(low, -high, 0.0)
    return high - tolerance <= gyro - agreement.rest_offset <= low + tolerance


GYROS = ('follows', 'frozen', 'sign-flipped', 'scaled 1.5', 'random')


@st.composite
def runs(draw):
    """(config, steps): steps of (t, wheel ω, gyro z or None, at rest, rest started); now and then a gap in
    the stamps longer than the window (a stalled driver: the window empties but for the sample held)."""
    config = dataclasses.replace(
        EstimatorConfig(), imu_check_window_s=draw(st.sampled_from([0.25, 0.1, 0.37])),
        imu_check_rad_s=draw(st.sampled_from([0.05, 0.01, 0.2])), imu_check_fraction=draw(st.sampled_from([0.1, 0.0, 0.5])),
        imu_check_time_s=draw(st.sampled_from([0.5, 0.05])))
    gyro_kind = draw(st.sampled_from(GYROS))
    lag_s = draw(st.floats(0.0, 0.3))
    bias, noise = draw(st.floats(-0.05, 0.05)), draw(st.sampled_from([0.0, 0.005, 0.03]))
    period_s = draw(st.sampled_from([0.005, 0.004, 0.01]))
    imu_every = draw(st.integers(1, 3))
    gap_every = draw(st.sampled_from([0, 23, 61]))
    rng = random.Random(draw(st.integers(0, 2**32 - 1)))
    # the wheels' yaw rate: holds, ramps, sign changes through zero, and standstills
    segments = draw(st.lists(st.tuples(st.sampled_from(['rest', 'hold', 'ramp']), st.floats(-6.0, 6.0),
                                       st.integers(5, 80)), min_size=2, max_size=8))
    history, steps, t, omega, frozen = [], [], 0.0, 0.0, None
    resting = False
    for kind, target, length in segments:
        start = omega
        for k in range(length):
            t += period_s * (1.0 + rng.uniform(-0.2, 0.2))
            if gap_every and len(steps) % gap_every == gap_every - 1:
                t += config.imu_check_window_s * rng.uniform(1.0, 3.0)
            omega = 0.0 if kind == 'rest' else target if kind == 'hold' else start + (target - start) * (k + 1) / length
            wheel = omega + rng.gauss(0.0, 0.01) if kind != 'rest' else 0.0
            history.append((t, omega))
            rest_started = kind == 'rest' and not resting
            resting = kind == 'rest'
            gyro = None
            if len(steps) % imu_every == 0:
                lagged = next((w for s, w in reversed(history) if s <= t - lag_s), history[0][1])
                true = {'follows': lagged, 'frozen': frozen if frozen is not None else lagged, 'sign-flipped': -lagged,
                        'scaled 1.5': 1.5 * lagged, 'random': rng.uniform(-6.0, 6.0)}[gyro_kind]
                frozen = true if frozen is None else frozen
                gyro = true + bias + rng.gauss(0.0, noise) if noise else true + bias
            steps.append((t, wheel, gyro, resting, rest_started))
    return config, steps


@settings(max_examples=300)
@given(run=runs())
def test_the_shortcut_gives_the_verdicts_and_shares_of_the_cell_walk(run):
    config, steps = run
    agreement, walk = ImuAgreement(config), CellWalk(config)
    for t, wheel, gyro, at_rest, rest_started in steps:
        verdict = agreement.update(t, wheel, gyro, at_rest, rest_started)
        assert verdict == walk.update(t, wheel, gyro, at_rest, rest_started), t
        assert agreement.rest_offset == walk.offset
        assert agreement._shares == walk.shares, t     # every cell's share, bit for bit
        assert agreement.share == walk.share and agreement.disagrees == walk.disagrees, t
        # the monotonic queues' window extremes (docs/estimation.md §3.6) are min() and max() over the window
        assert (agreement._lows[0][1], agreement._highs[0][1]) == (min(agreement._omegas), max(agreement._omegas)), t


def test_both_branches_are_exercised_on_consistent_and_inconsistent_gyros():
    """The comparison above can fail only where the shortcut is taken and where it is not: both occur, for a
    gyro that follows the wheels and for one that does not (the walk nearly always)."""
    config = EstimatorConfig()
    taken = {}
    for kind in ('follows', 'sign-flipped'):
        agreement, rng, counts = ImuAgreement(config), random.Random(5), [0, 0]
        for k in range(2000):
            t = 0.005 * k
            omega = 2.0 * math.sin(1.5 * t)
            gyro = (omega if kind == 'follows' else -omega) + rng.gauss(0.0, 0.005)
            agreement.update(t, omega, gyro, False, False)
            counts[took_the_shortcut(agreement, config, t, gyro)] += 1
        taken[kind] = counts
    assert all(walked > 0 and shortcut > 0 for walked, shortcut in taken.values()), taken
    assert taken['follows'][1] > taken['sign-flipped'][1], taken
