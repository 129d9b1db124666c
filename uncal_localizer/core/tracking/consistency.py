"""
Honest covariances for a filter whose measurement errors repeat from frame to frame.

The tracker (``tracking.Tracker``) fuses every frame as if its pixel errors were independent
of the previous frames'. They are not when the model misfits the same way frame after
frame: a lens the camera model cannot follow (plumb_bob k1, k2 on a fisheye 73 deg off
axis), a landmark mapped a few cm off, a detector's systematic corner offset. The fused
covariance then shrinks as 1 / frames while the error it causes stays: on the real fisheye
sequence darien_stairs the published camera centres had NEES mean 69 (3 is honest).

What this module measures: the correlation rho_k of each landmark's whitened posterior
residual (residual / pixel sigma, u and v) with its own residual k accepted frames earlier,
k = 1 .. ``max_lag``, pooled over landmarks and over time with a forgetting factor.
Independent errors give rho_k ~ 0; a persistent misfit gives rho_k near 1 over many lags.
Landmarks are matched by their world coordinates (the same map point), so no ids are needed.

What it changes: the covariance the tracker *reports* (pose and internals) is multiplied by
the integrated autocorrelation time

    tau = 1 + 2 sum_k rho_k      (over the initial positive lags, Geyer's truncation),

the factor by which a long average of such errors is more uncertain than one of independent
errors (frames fused / independent frames). Why the long-average factor for every estimate,
cold starts included, and not one scaled by the filter's memory (``inflation(memory)``
computes that one): measured on darien_stairs, a single frame's covariance under the lens
misfit is as overconfident as the fused one (its 29 cold starts: NEES median 78, mean
252), because a misfit that repeats over frames repeats across the neighbouring
landmarks of one frame too, which no statistic of one frame can see; the persistence over
time is its measurable symptom. The factor is then conservative where the misfit is mild
(darien_wall NEES 0.16 instead of 1.0; a simulated 1.5 cm map error 0.12 instead of 6.2),
never optimistic; white residuals (the simulator's pixel noise) leave it near 1.

The filter's own state covariance is left alone: it sets the gates and the Huber weights,
and inflating it there would widen the outlier gates by sqrt(tau) and let misdetections in,
while the estimate (the state's mean) is the same weighted average either way. Why this and
not a test of the innovations: the pixel sigma is estimated online from the same residuals,
so a frame's NIS stays near its dof however biased the fused pose is; the bias only shows
in the residuals' correlation over time.

The pipeline shares one monitor between its pinhole and distorted trackers (it measures the
lens and the map, not the track) and forgets it on ``LocalizerPipeline.reset``.
"""

from dataclasses import dataclass
import math
from typing import Dict, Optional

import numpy as np


@dataclass(frozen=True)
class ConsistencyConfig:
    """
    Settings of the residual-correlation monitor (see the module docstring).

    * ``enabled``: inflate the reported covariance (True); False reports the filter's own.
    * ``forgetting``: per-frame forgetting factor of the pooled correlation sums (0.98:
      about 50 frames of memory, so a changed scene or lens is followed within seconds).
    * ``max_inflation``: cap of the covariance factor (100).
    * ``max_lag``: the longest lag (accepted frames) whose correlation is measured (30: one
      second at 30 Hz, 3 s at the real sequences' 10 Hz).
    * ``min_pairs``: landmark pairs (same landmark in consecutive frames) pooled before the
      correlation is used; until then the inflation is 1 (20: rho's spread for white
      residuals is then about 1 / sqrt(2 * 20) = 0.16).
    """

    enabled: bool = True
    forgetting: float = 0.98
    max_inflation: float = 100.0
    max_lag: int = 30
    min_pairs: float = 20.0

    def __post_init__(self) -> None:
        """Refuse settings outside their ranges."""
        if not (0.0 < self.forgetting <= 1.0):
            raise ValueError(f'forgetting must be in (0, 1], got {self.forgetting}')
        if not (math.isfinite(self.max_inflation) and self.max_inflation >= 1.0):
            raise ValueError(f'max_inflation must be >= 1, got {self.max_inflation}')
        if not (math.isfinite(self.min_pairs) and self.min_pairs >= 0.0):
            raise ValueError(f'min_pairs must be >= 0, got {self.min_pairs}')
        if self.max_lag < 1:
            raise ValueError(f'max_lag must be >= 1, got {self.max_lag}')


class ResidualCorrelation:
    """
    Pooled autocorrelation of per-landmark whitened residuals over frames, and the inflation.

    ``observe(points, whitened, inliers)`` after every accepted frame; ``inflation()`` the
    factor for the reported covariance; ``reset()``. Landmarks are keyed by their world
    coordinates; lags count accepted frames.
    """

    def __init__(self, config: ConsistencyConfig = ConsistencyConfig()) -> None:
        """Start empty (inflation 1)."""
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget the pooled sums and the residual history."""
        lags = self.config.max_lag
        # Pooled sums per lag 1..max_lag: cross products, earlier squares, later squares and
        # landmark pairs (rows in that order).
        self._sums = np.zeros((4, lags))
        self._index: Dict[bytes, int] = {}
        self._history = np.zeros((lags, 2, 0))
        self._frame_of = np.zeros((lags, 0), dtype=np.int64)
        self._frame = 0
        # The history rows of the last frame's points, keyed by the points' bytes: a camera
        # sees the same landmarks frame after frame.
        self._rows: Optional[tuple] = None
        self._ones: Optional[np.ndarray] = None
        self._inflation: Optional[tuple] = None
        # For each frame % max_lag: the slot of each lag 1..max_lag and the lag of each slot.
        self._ring = [_ring_order(r, lags) for r in range(lags)]

    @property
    def correlations(self) -> np.ndarray:
        """Return the pooled correlation at lags 1..max_lag (0 where too few pairs)."""
        cross, earlier_square, later_square, pairs = self._sums
        denominator = np.sqrt(earlier_square * later_square)
        usable = (pairs >= self.config.min_pairs) & (denominator > 0.0)
        rho = np.divide(cross, denominator, out=np.zeros_like(cross), where=usable)
        return np.clip(rho, -1.0, 1.0)

    @property
    def correlation(self) -> float:
        """Return the pooled lag-one correlation, 0 before ``min_pairs``."""
        return float(self.correlations[0])

    def inflation(self, memory: float = 1.0) -> float:
        """
        Return the covariance factor of an estimate that weights past frames by memory^k.

        A filter whose frame k back carries weight memory^k in the estimate has, over errors
        with correlation rho_k at lag k, the variance

            sum_ij memory^(i+j) rho_|i-j| = (1 + 2 sum_k memory^k rho_k) sum_i memory^2i,

        the independent frames' variance times 1 + 2 sum_k memory^k rho_k: that factor is
        returned (at least 1, at most ``max_inflation``). memory 0 (a single frame) gives 1;
        memory near 1 gives the integrated autocorrelation time. The sum runs over the
        initial positive lags only (it stops at the first rho_k <= 0, as Geyer's
        initial-sequence estimator does), so white residuals' noisy correlations add
        nothing.
        """
        if not self.config.enabled or memory <= 0.0:
            return 1.0
        # Asked every frame and changed only by observe(): kept until then.
        cached = self._inflation
        if cached is not None and cached[0] == memory and cached[1] is self.config:
            return cached[2]
        # correlations' rho_k and the weighted sum, in floats (30 lags: fewer calls so)
        cross, earlier_square, later_square, pairs = self._sums.tolist()
        min_pairs = self.config.min_pairs
        weight, scale, total = 1.0, min(memory, 1.0), 0.0
        for k, pooled in enumerate(cross):
            denominator = math.sqrt(earlier_square[k] * later_square[k])
            rho = (min(max(pooled / denominator, -1.0), 1.0)
                   if pairs[k] >= min_pairs and denominator > 0.0 else 0.0)
            if rho <= 0.0:
                break
            weight *= scale
            total += weight * rho
        factor = 1.0 + 2.0 * total
        factor = float(min(max(factor, 1.0), self.config.max_inflation))
        self._inflation = (memory, self.config, factor)
        return factor

    def observe(self, points: np.ndarray, whitened: np.ndarray,
                inliers: Optional[np.ndarray] = None) -> None:
        """Pool one frame: (n, 3) world points, (n, 2) residuals / sigma, inlier mask."""
        ids, columns = self._rows_of(points)
        current = whitened.T                                          # (2, n)
        if inliers is not None and not np.all(inliers):
            ids = columns = ids[inliers]
            current = current[:, inliers]
        if not len(ids):
            return
        self._inflation = None
        lags = self.config.max_lag
        self._frame += 1
        frame = self._frame
        # The history is a ring over frames: slot = frame % max_lag, (slots, 2, landmarks).
        # The pooled sums are formed per slot and put in lag order after (slots: the slot of
        # each lag); an entry counts when its slot was last written at frame - lag.
        # ``columns`` is a slice when the rows are consecutive (a steady view): views, no
        # gathers.
        slots, lag_of_slot = self._ring[frame % lags]
        seen = self._frame_of[:, columns] == frame - lag_of_slot      # (slots, n)
        earlier = self._history[:, :, columns]                        # (slots, 2, n)
        if seen.all():
            # Every entry counts (the same landmarks for max_lag frames): nothing to blank,
            # and every lag pools all n landmarks.
            valid = self._all_valid(len(ids))
            pairs = float(len(ids))
        else:
            valid = seen.astype(float)
            earlier = earlier * valid[:, None, :]
            pairs = valid.sum(axis=1)
        earlier = earlier.reshape(lags, -1)                           # (slots, 2 n)
        flat = current.ravel()
        fresh = np.empty((4, lags))
        np.matmul(earlier, flat, out=fresh[0])
        np.einsum('ij,ij->i', earlier, earlier, out=fresh[1])
        np.matmul(valid, np.einsum('cn,cn->n', current, current), out=fresh[2])
        fresh[3] = pairs
        sums = self._sums
        sums *= self.config.forgetting
        sums += fresh[:, slots]
        slot = frame % lags
        self._history[slot][:, columns] = current
        self._frame_of[slot, columns] = frame

    def _all_valid(self, n: int) -> np.ndarray:
        """Return a read-only (max_lag, n) array of ones: every lag's n entries counted."""
        ones = self._ones
        if ones is None or ones.shape != (self.config.max_lag, n):
            ones = self._ones = np.ones((self.config.max_lag, n))
            ones.flags.writeable = False
        return ones

    def _rows_of(self, points: np.ndarray) -> tuple:
        """
        Return the history rows of the (n, 3) points, and them as a slice when consecutive.

        New landmarks are registered in order. Every point of the frame gets a row (inlier
        or not): rows are only bookkeeping, and the frame's rows are then reused while the
        points are the same.
        """
        key = (points.shape, points.dtype.str, points.tobytes())
        cached = self._rows
        if cached is not None and cached[0] == key:
            return cached[1], cached[2]
        rows = np.array([self._landmark(point.tobytes()) for point in points], dtype=np.intp)
        rows.flags.writeable = False
        columns = rows
        if len(rows) and np.array_equal(rows, np.arange(rows[0], rows[0] + len(rows))):
            columns = slice(int(rows[0]), int(rows[0]) + len(rows))
        self._rows = (key, rows, columns)
        return rows, columns

    def _landmark(self, key: bytes) -> int:
        """Return the landmark's row in the history, adding one for a new landmark."""
        index = self._index.get(key)
        if index is None:
            index = self._index[key] = len(self._index)
            rows = self._history.shape[2]
            if index >= rows:
                grow = max(16, rows)
                lags = self.config.max_lag
                self._history = np.concatenate((self._history, np.zeros((lags, 2, grow))),
                                               axis=2)
                self._frame_of = np.concatenate(
                    (self._frame_of, np.zeros((lags, grow), dtype=np.int64)), axis=1)
        return index


def _ring_order(residue: int, lags: int) -> tuple:
    """Return (slot of each lag 1..lags, lag of each slot (a column)) at residue mod lags."""
    lag = np.arange(1, lags + 1)
    slots = (residue - lag) % lags
    lag_of_slot = np.empty((lags, 1), dtype=np.int64)
    lag_of_slot[slots, 0] = lag
    return slots, lag_of_slot


__all__ = ['ConsistencyConfig', 'ResidualCorrelation']
