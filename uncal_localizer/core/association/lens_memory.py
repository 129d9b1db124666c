"""
The fisheye lens a track estimated, remembered for the cold starts after it ends.

The invariants index and the square search (``cold_start``, ``square_search``) hold for any
pinhole internals, not for a lens: through an uncalibrated fisheye (the raw darien_stairs
sequence, points up to 73 degrees off axis) a square marker's image is not a square's
perspective image, the cold start's free pinhole fit absorbs the lens over a few tags
only, and the twin test that refuses a staircase shifted by one step compares poses that
each explain a different part of the image. Measured there with every id hidden: 31 of
the 36 wrong associations came from such cold starts (whole tags taken for the tag one
step away, poses 0.26-1.7 m off), each after a fisheye track had ended.

A fisheye track (``tracking.lens.RadialTracker`` with ``fisheye1`` / ``fisheye2``)
estimates that lens with the pose: ``LensMemory`` keeps the best determined of its
accepted internals (``lens_spread_px``: a frame of few tags fitted u0 30 px off and
k2 = 0.83, and the cold start through that lens took 9 of 9 wrong, 2.3 m off), and a
later cold start searches the pixels undistorted through them (the pinhole image of the
same K, as a calibrated lens's ``lens.LensCorrection`` gives), where the index's
invariants and the square search hold again. The association found is per detection, so
it holds for the raw pixels the track then starts on. A lens is forgotten after
FORGET_AFTER_NS of cold starts that find nothing with it (a zoom or a changed lens while
no track ran: the raw pixels are searched again), and at a reset. Before any fisheye
track, ``anonymous.AnonymousAssociator._confirmed`` checks a pinhole answer through the
lens its own association fits.

The search through the lens fits free pinhole internals to the undistorted pixels, and
those can absorb the lens's error elsewhere: a wrong association whose fit needs other
internals than the lens's (frame mode, every id hidden: a staircase shifted by a tag
fitted at fx 546 where the lens has 287, 16 of 18 matches wrong, 1.9 m off) was
accepted. ``LensMemory.explained`` refits the association's pose with the lens held and
says which matches it explains on the raw pixels.

ROS-free.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from ..cameras import make_camera_model
from ..cameras.fisheye import FisheyeIntrinsics, make_fisheye_model, undistort_pixels
from ..candidate import Candidate, Intrinsics
from ..errors import LocalizationError
from ..pose import PoseEstimate
from ..refine import refine

FORGET_AFTER_NS = 10_000_000_000
# Information (per unit^2) that holds the lens's internals in ``explained``'s refit.
HELD_INFORMATION = 1e12
HELD_ITERATIONS = 30


@dataclass
class LensMemory:
    """The last fisheye internals a track published, and since when searches failed."""

    intrinsics: Optional[FisheyeIntrinsics] = None
    failing_since_ns: Optional[int] = None
    spread_px: float = float('inf')

    def remember(self, intrinsics: Intrinsics, spread_px: float = float('inf')) -> None:
        """
        Keep fisheye ``intrinsics`` determined to ``spread_px`` unless a sharper lens is kept.

        Other internals (a pinhole's, plumb_bob's) are ignored; a lens of unknown spread
        (inf) replaces only a lens of unknown spread.
        """
        if not (isinstance(intrinsics, FisheyeIntrinsics) and intrinsics.fx > 0.0
                and intrinsics.fy > 0.0):
            return
        if self.intrinsics is not None and not spread_px <= self.spread_px:
            return
        self.intrinsics = intrinsics
        self.spread_px = float(spread_px)
        self.failing_since_ns = None

    def forget(self) -> None:
        """Forget the lens (a reset)."""
        self.intrinsics = None
        self.failing_since_ns = None
        self.spread_px = float('inf')

    def searched(self, stamp_ns: int, found: bool) -> None:
        """Note a cold start with the lens; forget it after FORGET_AFTER_NS of failures."""
        if self.intrinsics is None or found:
            self.failing_since_ns = None
            return
        if self.failing_since_ns is None:
            self.failing_since_ns = int(stamp_ns)
        elif int(stamp_ns) - self.failing_since_ns >= FORGET_AFTER_NS:
            self.forget()

    def undistort(self, pixels: np.ndarray) -> tuple:
        """
        Return (pinhole pixels (n, 2), usable (n,) bool) of raw ``pixels`` through the lens.

        Without a lens the pixels as given, all usable. A pixel the lens never reaches
        (beyond 90 degrees, or where a non-monotonic lens folds back) is not usable.
        """
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
        if self.intrinsics is None:
            return pixels, np.ones(len(pixels), bool)
        seen = undistort_pixels(pixels, self.intrinsics)
        return seen, np.isfinite(seen).all(axis=1)

    def explained(self, points: np.ndarray, pixels: np.ndarray, start: Candidate,
                  threshold_px: float, sigma_px: float = 1.0) -> np.ndarray:
        """
        Return (n,) bool: the raw ``pixels`` the lens explains as images of ``points``.

        The pose (from ``start``'s rotation and translation) is refitted to the raw pixels
        through the lens with its internals held (a Cauchy loss at half ``threshold_px``,
        so a stray match does not drag the others), and a match is explained when its
        residual is under ``threshold_px``. All False without a lens or when the fit
        fails. Measured on the raw darien_stairs frames with every id hidden (frame mode,
        the cold starts through the lens): right associations 1.3-4.5 px at most
        (0.4-2.5 px RMS); the shifted staircase the free internals absorbed 33 px (1 of 18
        within 4 px), a tag's corners swapped 9.4 px (3 of 11).
        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
        none = np.zeros(len(pixels), bool)
        lens = self.intrinsics
        if lens is None or len(points) != len(pixels) or len(points) < 3:
            return none
        model = make_fisheye_model(make_camera_model('free'), 'fisheye3')
        mean = model.pack(lens)
        try:
            fit = refine(points, pixels, Candidate(start.rotation, start.translation, lens),
                         model, sigmas=np.full(len(points), float(sigma_px)),
                         robust_loss='cauchy', loss_scale_px=0.5 * threshold_px,
                         max_iterations=HELD_ITERATIONS,
                         prior=(mean, HELD_INFORMATION * np.eye(len(mean))))
        except (LocalizationError, np.linalg.LinAlgError, ValueError):
            return none
        residual = np.asarray(fit.residuals, dtype=float).reshape(-1, 2)
        if not np.isfinite(fit.params).all() or not np.isfinite(residual).all():
            return none
        return np.einsum('ij,ij->i', residual, residual) < threshold_px ** 2


def lens_spread_px(estimate: PoseEstimate) -> float:
    """
    Return how well a fisheye estimate fixes its lens: a pixel standard deviation.

    sqrt(fx^2 var(k1 + k2 + k3) + var(u0) + var(v0)): the spread of a point 1 rad (57
    degrees) off axis, theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6), from the
    coefficients (those estimated), plus the
    principal point's (held internals count 0). inf without a fisheye distortion estimate.
    """
    distortion = estimate.distortion
    if distortion is None or not isinstance(estimate.intrinsics, FisheyeIntrinsics):
        return float('inf')
    coefficients = np.asarray(distortion.covariance, dtype=float)
    variance = float(np.sum(coefficients)) * estimate.intrinsics.fx ** 2
    names = tuple(estimate.intrinsics_names)
    covariance = np.asarray(estimate.intrinsics_covariance, dtype=float)
    for name in ('u0', 'v0'):
        if name in names and covariance.ndim == 2:
            variance += float(covariance[names.index(name), names.index(name)])
    return math.sqrt(variance) if math.isfinite(variance) and variance >= 0.0 else float('inf')
