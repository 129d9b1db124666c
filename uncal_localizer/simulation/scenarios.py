"""
Named scenarios: a landmark map, a camera trajectory, internals over time, detection faults.

Every scenario is deterministic given its seed. Landmarks are reported only when they are
in front of the camera and inside the image; frames with too few are kept (they test the
localizer's refusals and recovery).
"""

from dataclasses import dataclass, field, replace
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from ..core.cameras.radial import RadialIntrinsics
from ..core.candidate import Candidate, Intrinsics
from ..core.synthetic import look_at
from ..maps.landmark_map import LandmarkMap

ROOM_CENTRE = np.array([3.0, 3.0, 1.2])


@dataclass(frozen=True)
class SimFrame:
    """One simulated capture: detections and the truth they came from."""

    stamp_ns: int
    ids: np.ndarray
    pixels: np.ndarray
    truth: Candidate
    wrong_id: np.ndarray


@dataclass(frozen=True)
class Scenario:
    """Everything a run needs; functions of time t (seconds) give the camera and internals."""

    name: str
    description: str
    landmark_map: LandmarkMap
    camera_at: Callable[[float], Tuple[np.ndarray, np.ndarray]]
    intrinsics_at: Callable[[float], Intrinsics]
    duration_s: float = 20.0
    rate_hz: float = 30.0
    sigma_px: float = 0.5
    image_size: Tuple[int, int] = (640, 480)
    wrong_id_fraction: float = 0.0
    dropout_probability: float = 0.0
    gaps_s: Tuple[Tuple[float, float], ...] = ()
    start_ns: int = 1_700_000_000_000_000_000
    margin_px: float = 4.0
    extra: Dict[str, float] = field(default_factory=dict)
    distortion_at: Optional[Callable[[float, Intrinsics], Tuple[float, float]]] = None

    def frames(self, seed: int = 0):
        """Yield the scenario's frames in time order."""
        rng = np.random.default_rng(seed)
        count = int(round(self.duration_s * self.rate_hz))
        for index in range(count):
            t = index / self.rate_hz
            stamp_ns = self.start_ns + int(round(t * 1e9))
            rotation, position = self.camera_at(t)
            truth = Candidate(rotation, -rotation @ position, self.internals_at(t))
            if self._dropped(t, rng):
                yield SimFrame(stamp_ns, np.zeros(0, np.int64), np.zeros((0, 2)), truth,
                               np.zeros(0, bool))
                continue
            yield self._observe(stamp_ns, truth, rng)

    def internals_at(self, t: float) -> Intrinsics:
        """Return the true internals at t: a RadialIntrinsics when the lens distorts."""
        k = self.intrinsics_at(t)
        if self.distortion_at is None:
            return k
        return RadialIntrinsics(k.fx, k.fy, k.u0, k.v0, *self.distortion_at(t, k))

    def _dropped(self, t: float, rng: np.random.Generator) -> bool:
        in_gap = any(start <= t < end for start, end in self.gaps_s)
        return in_gap or bool(rng.random() < self.dropout_probability)

    def _observe(self, stamp_ns: int, truth: Candidate, rng: np.random.Generator) -> SimFrame:
        points = self.landmark_map.positions
        depth = points @ truth.rotation[2] + truth.translation[2]
        front = depth > 0.2
        pixels = np.full((len(points), 2), np.nan)
        pixels[front] = truth.project(points[front])
        width, height = self.image_size
        m = self.margin_px
        seen = (front & (pixels[:, 0] >= m) & (pixels[:, 0] <= width - m)
                & (pixels[:, 1] >= m) & (pixels[:, 1] <= height - m))
        k1, k2 = getattr(truth.intrinsics, 'k1', 0.0), getattr(truth.intrinsics, 'k2', 0.0)
        if k1 or k2:
            # A real lens's field ends before its radial polynomial folds back: only rays
            # where the distorted radius still grows steadily reach the sensor.
            cam = points[front] @ truth.rotation.T + truth.translation
            r2 = np.einsum('ij,ij->i', cam[:, :2], cam[:, :2]) / cam[:, 2] ** 2
            steep = np.zeros(len(points), bool)
            steep[front] = 1.0 + r2 * (3.0 * k1 + 5.0 * k2 * r2) > 0.3
            seen &= steep
        ids = self.landmark_map.ids[seen].copy()
        observed = pixels[seen] + self.sigma_px * rng.standard_normal((len(ids), 2))
        wrong = np.zeros(len(ids), bool)
        if self.wrong_id_fraction > 0 and len(ids) > 1:
            wrong = rng.random(len(ids)) < self.wrong_id_fraction
            unused = np.setdiff1d(self.landmark_map.ids, ids)
            swapped = rng.permutation(np.flatnonzero(wrong))
            # Wrong ids: a detection carries another landmark's id (a mis-identification).
            if len(unused) >= len(swapped):
                ids[swapped] = rng.choice(unused, len(swapped), replace=False)
            else:
                ids[swapped] = ids[np.roll(swapped, 1)]
                wrong[:] = False
                wrong[swapped] = ids[swapped] != self.landmark_map.ids[seen][swapped]
        order = rng.permutation(len(ids))
        return SimFrame(stamp_ns, ids[order], observed[order], truth, wrong[order])


def room_map() -> LandmarkMap:
    """Return the example room of config/landmarks.yaml plus landmarks spread inside it."""
    rng = np.random.default_rng(2024)
    walls = []
    for along in np.linspace(0.4, 5.6, 6):
        for height in (0.3, 1.1, 1.9):
            jitter = rng.uniform(-0.15, 0.15, 2)
            walls += [(0.0, along + jitter[0], height + jitter[1]),
                      (6.0, along + jitter[1], height + jitter[0]),
                      (along + jitter[0], 0.0, height + jitter[1]),
                      (along + jitter[1], 6.0, height + jitter[0])]
    furniture = rng.uniform((0.5, 0.5, 0.2), (5.5, 5.5, 1.6), size=(16, 3))
    inner = furniture[np.linalg.norm(furniture[:, :2] - ROOM_CENTRE[:2], axis=1) > 1.5]
    positions = np.vstack((np.array(walls), inner))
    ids = np.arange(1, len(positions) + 1)
    return LandmarkMap.from_parameters(ids.tolist(), positions.reshape(-1).tolist())


def ceiling_map() -> LandmarkMap:
    """Return ceiling landmarks (z = 2.5) with a few hanging lower, as Sec. 3.1 asks."""
    rng = np.random.default_rng(7)
    xy = np.array([(x, y) for x in np.linspace(0.5, 5.5, 9) for y in np.linspace(0.5, 5.5, 9)])
    z = np.full(len(xy), 2.5)
    hanging = rng.choice(len(xy), 24, replace=False)
    z[hanging] = rng.uniform(1.8, 2.3, len(hanging))
    positions = np.column_stack((xy + rng.uniform(-0.15, 0.15, xy.shape), z))
    ids = np.arange(100, 100 + len(positions))
    return LandmarkMap.from_parameters(ids.tolist(), positions.reshape(-1).tolist())


def _orbit(radius: float = 1.6, period_s: float = 24.0, height: float = 1.2):
    """Move the camera on a circle around the room centre, looking across the room."""
    def camera_at(t: float):
        angle = 2 * np.pi * t / period_s
        position = ROOM_CENTRE + np.array([radius * np.cos(angle), radius * np.sin(angle),
                                           height - ROOM_CENTRE[2] + 0.15 * np.sin(angle * 3)])
        target = ROOM_CENTRE - 0.6 * (position - ROOM_CENTRE) * np.array([1, 1, 0])
        return look_at(position, target, roll=0.05 * np.sin(angle * 2)), position
    return camera_at


def _ground_robot(radius: float = 1.4, period_s: float = 24.0, height: float = 0.9):
    """Drive a horizontal camera on a ground robot around a loop (rotation about Z only)."""
    def camera_at(t: float):
        angle = 2 * np.pi * t / period_s
        position = np.array([3.0 + radius * np.cos(angle), 3.0 + radius * np.sin(angle),
                             height])
        heading = angle + np.pi / 2 + 0.6
        target = position + np.array([np.cos(heading), np.sin(heading), 0.0])
        return look_at(position, target), position
    return camera_at


def _ceiling_camera(period_s: float = 20.0, height: float = 0.4):
    """Move an upward-looking camera on a robot: rotation about the vertical axis only."""
    def camera_at(t: float):
        angle = 2 * np.pi * t / period_s
        position = np.array([3.0 + 1.0 * np.cos(angle), 3.0 + 1.0 * np.sin(angle), height])
        yaw = angle + np.pi / 2
        c, s = np.cos(yaw), np.sin(yaw)
        # Rows are the camera axes in the world: x, y turn with the yaw; optical z is up.
        rotation = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        return rotation, position
    return camera_at


def _zoom(base: float = 520.0, swing: float = 0.35, period_s: float = 10.0):
    """Smooth zoom: the focal length swings by +-swing; the principal point drifts with it."""
    def intrinsics_at(t: float) -> Intrinsics:
        fx = base * (1.0 + swing * np.sin(2 * np.pi * t / period_s))
        return Intrinsics(fx, 0.985 * fx, 322.0 + 0.01 * (fx - base), 238.0)
    return intrinsics_at


def _fixed(fx: float = 520.0) -> Callable[[float], Intrinsics]:
    return lambda t: Intrinsics(fx, 0.985 * fx, 322.0, 238.0)


def _steps(levels=(480.0, 760.0, 560.0, 900.0), every_s: float = 5.0):
    """Sudden zoom steps: the focal length jumps every `every_s` seconds."""
    def intrinsics_at(t: float) -> Intrinsics:
        fx = levels[int(t // every_s) % len(levels)]
        return Intrinsics(fx, 0.985 * fx, 322.0 + 0.01 * (fx - 480.0), 238.0)
    return intrinsics_at


def _zoom_distortion(base: float = 520.0, wide: float = -0.15, tele: float = -0.05,
                     swing: float = 0.35):
    """
    Barrel distortion that follows the zoom (plumb_bob k1; k2 = 0).

    k1 goes linearly from ``wide`` at the widest focal length base (1 - swing) to ``tele``
    at the longest, base (1 + swing), as a zoom lens's barrel fades towards its tele end.
    """
    def distortion_at(t: float, k: Intrinsics) -> Tuple[float, float]:
        share = (k.fx / base - (1.0 - swing)) / (2.0 * swing)
        return wide + (tele - wide) * float(np.clip(share, 0.0, 1.0)), 0.0
    return distortion_at


def build(name: str, duration_s: Optional[float] = None) -> Scenario:
    """Return the named scenario (see SCENARIOS for the names)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario '{name}'; choose one of {', '.join(SCENARIOS)}")
    description, make = SCENARIOS[name]
    scenario = make()
    scenario = replace(scenario, name=name, description=description)
    return scenario if duration_s is None else replace(scenario, duration_s=duration_s)


def _room(**kwargs) -> Scenario:
    defaults = {'name': '', 'description': '', 'landmark_map': room_map(),
                'camera_at': _orbit(), 'intrinsics_at': _zoom()}
    defaults.update(kwargs)
    return Scenario(**defaults)


SCENARIOS = {
    'smooth_zoom': ('camera orbiting the room while zooming smoothly (the demo)', _room),
    'fixed_internals': ('camera orbiting the room, internals constant',
                        lambda: _room(intrinsics_at=_fixed())),
    'zoom_steps': ('sudden zoom steps every 5 s', lambda: _room(intrinsics_at=_steps())),
    'dropouts': ('10 % of frames lost and a 1.5 s detector outage',
                 lambda: _room(dropout_probability=0.1, gaps_s=((8.0, 9.5),))),
    'outliers': ('25 % of detections carry a wrong landmark id',
                 lambda: _room(wrong_id_fraction=0.25)),
    'ground_robot': ('horizontal camera on a ground robot (rotation about the vertical)',
                     lambda: _room(camera_at=_ground_robot(), intrinsics_at=_zoom(swing=0.2))),
    'distorted_zoom': ('smooth zoom through a barrel lens whose k1 follows the zoom '
                       '(-0.15 wide to -0.05 tele)',
                       lambda: _room(distortion_at=_zoom_distortion())),
    'distorted_fixed': ('internals constant, barrel lens k1 = -0.25, k2 = 0.05',
                        lambda: _room(intrinsics_at=_fixed(),
                                      distortion_at=lambda t, k: (-0.25, 0.05))),
    'ceiling': ('upward-looking camera under ceiling landmarks',
                lambda: _room(landmark_map=ceiling_map(), camera_at=_ceiling_camera(),
                              intrinsics_at=_zoom(base=420.0, swing=0.2))),
}

# The wall scenarios (walls.py) are built from Scenario above.
from .walls import WALL_SCENARIOS  # noqa: E402, I100
SCENARIOS.update(WALL_SCENARIOS)
