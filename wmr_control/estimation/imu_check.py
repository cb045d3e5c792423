"""Whether the IMU agrees with the wheels: a lag-tolerant check of its gyro against the encoders' yaw rate
(docs/estimation.md §3.12)."""
from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque

from wmr_control.estimation.config import EstimatorConfig


IMU_CHECK_REFUSE, IMU_CHECK_ACCEPT = 0.6, 0.2   # the disagreeing share that stops / resumes using the IMU (§3.12)
IMU_CHECK_LAGS = 11        # candidate IMU lags, 0 to imu_check_window_s (cells of 25 ms by default; §3.12)


class ImuAgreement:
    """Whether the IMU may be used: its gyro z against the wheels' yaw rate, which the wheels measure
    without slip (docs/estimation.md §1, §3.12), tolerant of an IMU that lags the odometry.

    For each cell of candidate lags [L_j, L_(j+1)], L_j = j·W/(IMU_CHECK_LAGS − 1) up to W =
    imu_check_window_s, a gyro sample (minus o, its difference from the wheels' ω averaged over the last
    standstill: the bias as the wheels see it) disagrees in the cell when it is outside the range of the
    wheels' ω held over [t − L_(j+1), t − L_j], widened by imu_check_rad_s + imu_check_fraction·|ω|;
    the share of disagreeing samples is averaged exponentially over imu_check_time_s per cell. A
    healthy gyro lagging by L ≤ W agrees in the cell holding L, so the smallest share stays ~0; a frozen, sign-flipped or wrongly framed gyro disagrees
    at every lag during any turn, even one whose yaw rate swings through zero; a stalled driver's burst
    of old samples disagrees only while it lasts. A sample is used only if it agrees in the cell of the
    smallest share, the lag estimate (else neither is its accelerometer: the same sample); that share above IMU_CHECK_REFUSE:
    the IMU is refused; below IMU_CHECK_ACCEPT: used again. Decided from the inputs alone, once per
    live step, so a replay decides as the step did."""

    def __init__(self, config: EstimatorConfig, rest_offset: float = 0.0) -> None:
        self._window_s = config.imu_check_window_s
        self._cell_ends = [config.imu_check_window_s * j / (IMU_CHECK_LAGS - 1) for j in range(1, IMU_CHECK_LAGS)]
        self._limit = config.imu_check_rad_s
        self._fraction = config.imu_check_fraction
        self._time_s = config.imu_check_time_s
        self._times: list[float] = []
        self._omegas: list[float] = []
        # the window's min and max ω without a pass over it: (sample number, ω) in deques whose ω rises / falls
        # from the oldest (the extremum) to the newest (a monotonic queue; the same floats as min() and max())
        self._lows: deque[tuple[int, float]] = deque()
        self._highs: deque[tuple[int, float]] = deque()
        self._samples = 0                    # the wheels' samples added so far (numbers the deques' entries)
        self._last_t: float | None = None
        self._rest_sum, self._rest_n = 0.0, 0
        self._shares = [0.0] * (IMU_CHECK_LAGS - 1)
        self.rest_offset = rest_offset       # o: gyro z − wheel ω at the last standstill (rad/s)
        self.share = 0.0                     # the smallest disagreeing share over the lags
        self.disagrees = False               # refused: the share passed IMU_CHECK_REFUSE and not yet IMU_CHECK_ACCEPT
        self.reason = ''

    def update(self, t: float, wheel_omega: float, gyro_z: float | None, at_rest: bool, rest_started: bool) -> bool:
        """Add the step of time t; True when its IMU sample (gyro_z, None: no sample) may be used."""
        times, omegas, lows, highs = self._times, self._omegas, self._lows, self._highs
        omega = float(wheel_omega)                     # plain floats: numpy scalars cost 4× in comparisons
        times.append(t)                                # the wheels' (t, ω) over the window and the sample before
        omegas.append(omega)
        number = self._samples
        self._samples = number + 1
        while lows and lows[-1][1] >= omega:           # entries the new sample outlasts can no longer be the min
            lows.pop()
        lows.append((number, omega))
        while highs and highs[-1][1] <= omega:
            highs.pop()
        highs.append((number, omega))
        horizon = t - self._window_s
        if len(times) > 1 and times[1] <= horizon:     # keep the sample held at the horizon
            drop = bisect_right(times, horizon) - 1
            del times[:drop], omegas[:drop]
            oldest = number + 1 - len(times)
            while lows[0][0] < oldest:
                lows.popleft()
            while highs[0][0] < oldest:
                highs.popleft()
        if gyro_z is None:
            return True
        gyro_z = float(gyro_z)
        if rest_started:
            self._rest_sum, self._rest_n = 0.0, 0
        if at_rest:
            self._rest_sum += gyro_z - omegas[-1]
            self._rest_n += 1
            self.rest_offset = self._rest_sum / self._rest_n
        gyro = gyro_z - self.rest_offset
        last_t, self._last_t = self._last_t, t
        weight = 1.0 if last_t is None else min(1.0, (t - last_t) / self._time_s)
        limit, fraction, shares = self._limit, self._fraction, self._shares
        low, high = lows[0][1], highs[0][1]           # over the window: every cell's samples among them
        tolerance = limit + fraction * max(low, -high, 0.0)   # <= every cell's (its max |ω| >= this)
        if high - tolerance <= gyro <= low + tolerance:
            # then the gyro is inside every cell's band [min − tol, max + tol] (rounding is monotonic, so
            # this holds for the floats too): it agrees at every lag, no cell walk (the common case)
            shares[:] = [share + weight * (0.0 - share) for share in shares]
            best, usable = min(shares), True
        else:
            best, usable = math.inf, False
            index = len(times) - 1
            j = 0
            for lag in self._cell_ends:                    # cell j: the wheels' ω held over [t − L_(j+1), t − L_j]
                low = high = omegas[index]                 # the sample held at t − L_j ...
                at = t - lag + 1e-9                        # (a sample stamped at t − L is held from then)
                while index > 0 and times[index] > at:     # ... back to the one held at t − L_(j+1): one walk
                    index -= 1
                    omega = omegas[index]
                    if omega < low:
                        low = omega
                    elif omega > high:
                        high = omega
                tolerance = limit + fraction * (high if high > -low else -low)
                disagreeing = gyro < low - tolerance or gyro > high + tolerance
                share = shares[j] + weight * (disagreeing - shares[j])
                shares[j] = share
                j += 1
                if share < best:                           # the best cell: the lag estimate (ties: the shortest lag)
                    best, usable = share, not disagreeing
        self.share = best
        if best > IMU_CHECK_REFUSE and not self.disagrees:
            self.disagrees = True
            self.reason = (f'IMU disagrees with the wheels: gyro z {gyro:.3f} rad/s (bias removed) against their yaw rate '
                           f'{omegas[-1]:.3f} rad/s now, at every lag up to {self._window_s:g} s, persistently')
        elif best < IMU_CHECK_ACCEPT:
            self.disagrees = False
        return usable and not self.disagrees
