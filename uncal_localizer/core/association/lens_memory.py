"""
The fisheye lens a track estimated, remembered for the cold starts after it ends.

The invariants index and the square search (``cold_start``, ``squares``) hold for any
pinhole internals, not for a lens: through an uncalibrated fisheye (the raw darien_stairs
sequence, points up to 73 degrees off axis) a square marker's image is not a square's
perspective image, the cold start's free pinhole fit absorbs the lens over a few tags
only, and the twin test that refuses a staircase shifted by one step compares poses that
each explain a different part of the image. Measured there with every id hidden: 29 of
the 36 wrong associations came from such cold starts (whole tags taken for the tag one
step away, poses 0.26-1.7 m off), each after a fisheye track had ended.

A fisheye track (``tracking_lens.RadialTracker`` with ``fisheye1`` / ``fisheye2``)
estimates that lens with the pose: ``LensMemory`` keeps its last accepted internals, and a
later cold start searches the pixels undistorted through them (the pinhole image of the
same K, as a calibrated lens's ``lens.LensCorrection`` gives), where the index's
invariants and the square search hold again. The association found is per detection, so
it holds for the raw pixels the track then starts on. A lens is forgotten after
FORGET_AFTER_NS of cold starts that find nothing with it (a zoom or a changed lens while
no track ran: the raw pixels are searched again), and at a reset.

ROS-free.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..candidate import Intrinsics
from ..fisheye import FisheyeIntrinsics, undistort_pixels

FORGET_AFTER_NS = 10_000_000_000


@dataclass
class LensMemory:
    """The last fisheye internals a track published, and since when searches failed."""

    intrinsics: Optional[FisheyeIntrinsics] = None
    failing_since_ns: Optional[int] = None

    def remember(self, intrinsics: Intrinsics) -> None:
        """Keep ``intrinsics`` when they are a fisheye lens's (a track's accepted frame)."""
        if isinstance(intrinsics, FisheyeIntrinsics) and intrinsics.fx > 0.0 and \
                intrinsics.fy > 0.0:
            self.intrinsics = intrinsics
            self.failing_since_ns = None

    def forget(self) -> None:
        """Forget the lens (a reset)."""
        self.intrinsics = None
        self.failing_since_ns = None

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
