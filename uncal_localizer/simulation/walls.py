"""
Wall scenarios: landmarks on one wall (exactly planar or with relief) or on two at a corner.

The most common real layout is a wall of tags. One view of a plane fixes only 8 of the 10
pose + internal unknowns; a camera that looks at the wall from different directions fixes
them all over time (Zhang's calibration). The camera here walks in front of the wall along
an arc, looking at points that move over it, so its direction to the wall changes by about
+-30 degrees, while it zooms (500-800 px). The internals have what real cameras have and
the model 'focal' ignores: a principal point 10-40 px off the image centre and pixels up
to 2 % non-square, both constant (so a tracker given them, "oracle internals", is exact).
20 s at 30 Hz, 640 x 480.
"""

from typing import Callable, Dict, Tuple

import numpy as np

from .scenarios import Scenario
from ..core.candidate import Intrinsics
from ..core.synthetic import look_at
from ..maps.landmark_map import LandmarkMap

IMAGE_SIZE = (640, 480)


def wall_map(relief_m: float = 0.0, seed: int = 16) -> LandmarkMap:
    """Return 120 landmarks on the wall y = 0 (x in [-2, 2], z in [0.3, 2.3] m)."""
    rng = np.random.default_rng(seed)
    grid = np.array([(x, z) for x in np.linspace(-2.0, 2.0, 12)
                     for z in np.linspace(0.3, 2.3, 10)])
    grid += rng.uniform(-0.08, 0.08, grid.shape)
    depth = rng.uniform(-0.5 * relief_m, 0.5 * relief_m, len(grid)) if relief_m else \
        np.zeros(len(grid))
    positions = np.column_stack((grid[:, 0], depth, grid[:, 1]))
    ids = np.arange(1000, 1000 + len(positions))
    return LandmarkMap.from_parameters(ids.tolist(), positions.reshape(-1).tolist())


def corner_map(seed: int = 17) -> LandmarkMap:
    """Return 120 landmarks on two walls meeting at the corner x = y = 0 (60 on each)."""
    rng = np.random.default_rng(seed)
    along = np.array([(a, z) for a in np.linspace(0.3, 3.0, 10)
                      for z in np.linspace(0.3, 2.3, 6)])
    along += rng.uniform(-0.06, 0.06, along.shape)
    first = np.column_stack((along[:, 0], np.zeros(len(along)), along[:, 1]))
    second = np.column_stack((np.zeros(len(along)), along[::-1, 0], along[:, 1]))
    positions = np.vstack((first, second))
    ids = np.arange(2000, 2000 + len(positions))
    return LandmarkMap.from_parameters(ids.tolist(), positions.reshape(-1).tolist())


def _walk_in_front(distance: float = 3.2, span: float = 1.6, period_s: float = 8.0):
    """Walk along an arc in front of the wall y = 0 (camera at y < 0) and look across it."""
    def camera_at(t: float):
        phase = 2.0 * np.pi * t / period_s
        position = np.array([span * np.sin(phase), -distance + 0.4 * np.cos(2.0 * phase),
                             1.3 + 0.25 * np.sin(1.5 * phase)])
        target = np.array([-0.5 * span * np.sin(phase + 0.6), 0.0,
                           1.3 + 0.3 * np.cos(phase)])
        return look_at(position, target, roll=0.04 * np.sin(2.0 * phase)), position
    return camera_at


def _look_into_corner(period_s: float = 8.0):
    """Move on an arc facing the corner at x = y = 0 from the room's inside (x, y > 0)."""
    def camera_at(t: float):
        phase = 2.0 * np.pi * t / period_s
        bearing = 0.25 * np.pi + 0.35 * np.sin(phase)
        radius = 3.4 + 0.3 * np.cos(2.0 * phase)
        position = np.array([radius * np.cos(bearing), radius * np.sin(bearing),
                             1.3 + 0.2 * np.sin(1.5 * phase)])
        target = np.array([0.6 + 0.4 * np.sin(phase + 1.0), 0.6 - 0.4 * np.sin(phase + 1.0),
                           1.3])
        return look_at(position, target, roll=0.03 * np.sin(2.0 * phase)), position
    return camera_at


def _zoom(principal_point: Tuple[float, float], aspect: float, low: float = 500.0,
          high: float = 800.0, period_s: float = 12.0) -> Callable[[float], Intrinsics]:
    """Zoom between low and high px (fx); fy = fx / aspect; a constant principal point."""
    middle, swing = 0.5 * (low + high), 0.5 * (high - low)

    def intrinsics_at(t: float) -> Intrinsics:
        fx = middle + swing * np.sin(2.0 * np.pi * t / period_s)
        return Intrinsics(fx, fx / aspect, *principal_point)
    return intrinsics_at


def _wall(**kwargs) -> Scenario:
    defaults = {'name': '', 'description': '', 'landmark_map': wall_map(),
                'camera_at': _walk_in_front(), 'image_size': IMAGE_SIZE,
                'intrinsics_at': _zoom((346.0, 225.0), 1.02), 'sigma_px': 0.7}
    defaults.update(kwargs)
    return Scenario(**defaults)


WALL_SCENARIOS: Dict[str, Tuple[str, Callable[[], Scenario]]] = {
    'wall': ('120 landmarks on one flat wall; principal point 30 px off centre, aspect '
             '1.02, zoom 500-800 px, sigma 0.7 px', _wall),
    'wall_relief': ('the wall with 10 cm of relief; principal point 16 px off, aspect 1.01, '
                    'sigma 0.5 px',
                    lambda: _wall(landmark_map=wall_map(relief_m=0.10), sigma_px=0.5,
                                  intrinsics_at=_zoom((332.0, 250.0), 1.01))),
    'wall_corner': ('landmarks on two walls at a corner; principal point 35 px off, aspect '
                    '1.00, sigma 1 px',
                    lambda: _wall(landmark_map=corner_map(), camera_at=_look_into_corner(),
                                  sigma_px=1.0, intrinsics_at=_zoom((292.0, 262.0), 1.0))),
}
