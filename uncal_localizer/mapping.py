"""
Build a landmark map from detections seen by a camera whose poses are known (ROS-free).

The structure problem of Sec. 2.2 (``core.structure.triangulate``): camera poses known
(e.g. from motion capture), internals unknown, landmark positions wanted. This module adds
what a long-running mapper needs around that solver:

* :class:`PoseBuffer`: camera poses by stamp; ``pose_at`` interpolates (position linear,
  rotation slerp) between the two poses bracketing a stamp, and refuses with a reason
  outside the buffered range or when a bracketing pose is farther than the tolerance.
* :class:`MapBuilder`: keeps keyframes (a view is kept only when the camera moved or
  turned enough since every keyframe, or it sees a landmark no keyframe saw), decides
  which landmarks are ready (seen in ``min_views`` keyframes whose centres subtend at least
  ``min_baseline_deg`` at the landmark), and triangulates the ready ones with a bounded
  number of views per call: per landmark the most spread ``max_views_per_landmark``
  keyframes, and at most ``max_views_per_call`` views overall. Only landmarks whose
  keyframes changed since their last estimate are solved again (incremental). Fixed
  landmarks (a known map) are kept as given: their pixels help fix the internals of the
  views, their estimates are thrown away.
* ``save_state`` / ``load_state``: keyframes, estimates and fixed landmarks in one npz
  file, written atomically (temp file, fsync, os.replace), so a restart loses nothing.

Pose convention as in ``core``: world->camera X_cam = R X_world + t; the camera centre is
-R^T t. Work is split into ``plan_triangulation`` / ``solve_job`` / ``apply_result`` so
that a node can solve outside its lock (``triangulate_ready`` runs all three).
"""

from dataclasses import asdict, dataclass, field
import json
import math
import time
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .core.candidate import Intrinsics
from .core.errors import LocalizationError
from .core.rotations import quaternion_to_rotation, rotation_to_quaternion
from .core.structure import (STRUCTURE_DISTORTIONS, STRUCTURE_MODELS, StructureResult,
                             triangulate, View)
from .files.atomic_file import atomic_write
from .lens import lens_from_parameters, LensCorrection
from .maps.landmark_map import LandmarkMap

STATE_VERSION = 1
NANOSECONDS_PER_SECOND = 1_000_000_000


class MappingError(ValueError):
    """A mapping input or state file is invalid; the message says which and why."""


@dataclass(frozen=True)
class CameraPose:
    """A camera pose at a stamp: world->camera ``rotation`` R and ``translation`` t."""

    stamp_ns: int
    rotation: np.ndarray
    translation: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """Return the camera centre in the world, -R^T t."""
        return -self.rotation.T @ self.translation


def camera_pose_from_position_quaternion(stamp_ns: int, position: Sequence[float],
                                         quaternion: Sequence[float]) -> CameraPose:
    """
    Return the CameraPose of a camera frame given in the map (a PoseStamped's pose).

    ``position`` is the camera centre in the map and ``quaternion`` (x, y, z, w) the camera
    frame's orientation in the map (camera -> map); R is its transpose.
    """
    position = np.asarray(position, dtype=float)
    quaternion = np.asarray(quaternion, dtype=float)
    if position.shape != (3,) or quaternion.shape != (4,) or not (
            np.isfinite(position).all() and np.isfinite(quaternion).all()):
        raise MappingError('a camera pose needs 3 finite position values and a finite '
                           'quaternion (x, y, z, w)')
    norm = float(np.linalg.norm(quaternion))
    if abs(norm - 1.0) > 1e-3:
        raise MappingError(f'camera pose quaternion has norm {norm:.6g}; expected 1')
    rotation = quaternion_to_rotation(quaternion).T
    return CameraPose(int(stamp_ns), rotation, -rotation @ position)


def slerp(q0: np.ndarray, q1: np.ndarray, fraction: float) -> np.ndarray:
    """Return the unit quaternion a ``fraction`` of the way from q0 to q1 (shortest arc)."""
    q0 = np.asarray(q0, dtype=float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=float) / np.linalg.norm(q1)
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + fraction * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(min(dot, 1.0))
    s = math.sin(theta)
    return (math.sin((1.0 - fraction) * theta) * q0 + math.sin(fraction * theta) * q1) / s


class PoseBuffer:
    """
    Camera poses sorted by stamp, bounded in time; interpolates between bracketing poses.

    ``tolerance_ns``: both bracketing poses must lie within this of the queried stamp (an
    exact stamp match always succeeds). ``horizon_ns``: poses older than this before the
    newest one are dropped. Poses may arrive out of order; a repeated stamp replaces.
    """

    def __init__(self, tolerance_ns: int, horizon_ns: int = 30 * NANOSECONDS_PER_SECOND):
        """Create an empty buffer."""
        if tolerance_ns < 0 or horizon_ns <= 0:
            raise MappingError('tolerance_ns must be >= 0 and horizon_ns > 0')
        self.tolerance_ns = int(tolerance_ns)
        self.horizon_ns = int(horizon_ns)
        self._stamps: List[int] = []
        self._positions: List[np.ndarray] = []
        self._quaternions: List[np.ndarray] = []

    def __len__(self) -> int:
        """Return the number of buffered poses."""
        return len(self._stamps)

    @property
    def newest_ns(self) -> Optional[int]:
        """Return the newest buffered stamp (None when empty)."""
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_ns(self) -> Optional[int]:
        """Return the oldest buffered stamp (None when empty)."""
        return self._stamps[0] if self._stamps else None

    def add(self, pose: CameraPose) -> None:
        """Insert a pose (world->camera) at its stamp."""
        stamp = int(pose.stamp_ns)
        index = int(np.searchsorted(self._stamps, stamp))
        quaternion = rotation_to_quaternion(pose.rotation.T)
        if index < len(self._stamps) and self._stamps[index] == stamp:
            self._positions[index] = pose.position
            self._quaternions[index] = quaternion
        else:
            self._stamps.insert(index, stamp)
            self._positions.insert(index, pose.position)
            self._quaternions.insert(index, quaternion)
        cut = int(np.searchsorted(self._stamps, self._stamps[-1] - self.horizon_ns))
        if cut:
            del self._stamps[:cut], self._positions[:cut], self._quaternions[:cut]

    def pose_at(self, stamp_ns: int) -> Tuple[Optional[CameraPose], str]:
        """
        Return (the interpolated pose, '') or (None, why not).

        Reasons start with 'no camera pose', 'before', 'after' (the stamp is newer than
        every pose: a later pose may still come) or 'gap'.
        """
        stamp = int(stamp_ns)
        if not self._stamps:
            return None, 'no camera pose received yet'
        index = int(np.searchsorted(self._stamps, stamp))
        if index < len(self._stamps) and self._stamps[index] == stamp:
            return self._pose(stamp, self._positions[index], self._quaternions[index]), ''
        if index == 0:
            return None, (f'before the buffered poses (oldest {self._stamps[0]} ns, '
                          f'stamp {stamp} ns)')
        if index == len(self._stamps):
            return None, (f'after the buffered poses (newest {self._stamps[-1]} ns, '
                          f'stamp {stamp} ns)')
        before, after = self._stamps[index - 1], self._stamps[index]
        worst = max(stamp - before, after - stamp)
        if worst > self.tolerance_ns:
            return None, (f'gap: the bracketing camera poses are {1e-9 * (after - before):.3f}'
                          f' s apart; each must be within {1e-9 * self.tolerance_ns:.3f} s '
                          'of the stamp')
        fraction = (stamp - before) / (after - before)
        position = ((1.0 - fraction) * self._positions[index - 1]
                    + fraction * self._positions[index])
        quaternion = slerp(self._quaternions[index - 1], self._quaternions[index], fraction)
        return self._pose(stamp, position, quaternion), ''

    @staticmethod
    def _pose(stamp: int, position: np.ndarray, quaternion: np.ndarray) -> CameraPose:
        rotation = quaternion_to_rotation(quaternion).T
        return CameraPose(stamp, rotation, -rotation @ position)


@dataclass(frozen=True)
class MapBuilderConfig:
    """
    Settings of :class:`MapBuilder`.

    ``intrinsics`` (fx, fy, u0, v0) is required by model 'calibrated' and a starting
    point otherwise. A view is a keyframe when, against every keyframe, the camera moved
    ``keyframe_min_translation_m`` or turned ``keyframe_min_rotation_deg``, or it sees a
    landmark no keyframe saw; views with fewer than ``min_landmarks_per_view`` landmarks
    are refused. An estimate is exported only when its baseline is at least
    ``min_baseline_deg`` and the largest axis of its covariance at most
    ``max_position_sigma_m`` (1 sigma). Lens distortion: ``distortion`` 'radial1' /
    'radial2' estimates plumb_bob k1 (k2), 'fisheye1' / 'fisheye2' the equidistant lens's,
    with the internals in every solve (per view with 'free'); a lens known from a
    calibration (``distortion_coefficients`` in ``distortion_model``, with its K in
    ``intrinsics``) is undistorted as views arrive (``lens.LensCorrection``), so keyframes
    hold pinhole pixels of that K.
    """

    model: str = 'free'
    min_views: int = 3
    min_baseline_deg: float = 5.0
    max_views_per_landmark: int = 20
    max_views_per_call: int = 60
    max_landmarks_per_call: int = 400
    keyframe_min_translation_m: float = 0.05
    keyframe_min_rotation_deg: float = 5.0
    min_landmarks_per_view: int = 3
    max_keyframes: int = 5000
    inlier_threshold_px: float = 3.0
    max_position_sigma_m: float = 0.2
    intrinsics: Optional[Tuple[float, float, float, float]] = None
    distortion: str = 'none'
    distortion_model: str = 'plumb_bob'
    distortion_coefficients: Tuple[float, ...] = ()

    def __post_init__(self) -> None:
        """Refuse inconsistent settings with a message naming the setting."""
        if self.distortion not in STRUCTURE_DISTORTIONS:
            raise MappingError(f'distortion {self.distortion!r} is not one of '
                               f'{STRUCTURE_DISTORTIONS}')
        if self.distortion != 'none' and (self.model == 'calibrated'
                                          or self.distortion_coefficients):
            raise MappingError(f'distortion {self.distortion} estimates the lens: not with '
                               'model calibrated nor with known distortion_coefficients')
        try:
            self.lens()
        except ValueError as error:
            raise MappingError(str(error)) from None
        if self.model not in STRUCTURE_MODELS:
            raise MappingError(f'model {self.model!r} is not one of {STRUCTURE_MODELS}')
        floor = 3 if self.model == 'free' else 2
        if self.min_views < 2:
            raise MappingError('min_views must be >= 2 (one view gives only a ray)')
        if self.max_views_per_landmark < max(self.min_views, floor):
            raise MappingError(f'max_views_per_landmark ({self.max_views_per_landmark}) must '
                               f'be >= min_views ({self.min_views}) and >= {floor}')
        if self.max_views_per_call < self.max_views_per_landmark:
            raise MappingError('max_views_per_call must be >= max_views_per_landmark')
        if not self.max_position_sigma_m > 0.0:
            raise MappingError('max_position_sigma_m must be > 0')
        if not 0.0 <= self.min_baseline_deg < 180.0:
            raise MappingError('min_baseline_deg must be in [0, 180)')
        if self.model == 'calibrated' and self.intrinsics is None:
            raise MappingError("model 'calibrated' needs intrinsics (fx, fy, u0, v0)")
        if self.intrinsics is not None and len(self.intrinsics) != 4:
            raise MappingError('intrinsics must be 4 values: fx, fy, u0, v0')

    def lens(self) -> Optional[LensCorrection]:
        """Return the known lens of ``distortion_coefficients``, or None."""
        intrinsics = None if self.intrinsics is None else Intrinsics(*self.intrinsics)
        return lens_from_parameters(self.distortion_coefficients, self.distortion_model,
                                    intrinsics)


@dataclass
class Keyframe:
    """A kept view: pose, observations, and the internals last estimated for it."""

    stamp_ns: int
    rotation: np.ndarray
    translation: np.ndarray
    ids: np.ndarray
    pixels: np.ndarray
    sigmas: Optional[np.ndarray]
    intrinsics: Optional[np.ndarray] = None

    @property
    def position(self) -> np.ndarray:
        """Return the camera centre, -R^T t."""
        return -self.rotation.T @ self.translation


@dataclass
class LandmarkEstimate:
    """The latest estimate of one landmark and whether it is good enough to export."""

    position: np.ndarray
    covariance: np.ndarray
    baseline_deg: float
    views_used: int
    keyframes_seen: int
    determined: bool
    reason: str = ''


@dataclass(frozen=True)
class AddResult:
    """What ``add_view`` did with a view: kept as keyframe or not, and why."""

    keyframe: bool
    reason: str


@dataclass(frozen=True)
class TriangulationJob:
    """A planned solve: the views (bounded) and the landmarks it is for."""

    views: Tuple[View, ...]
    keyframe_indices: Tuple[int, ...]
    landmark_ids: Tuple[int, ...]
    seen_counts: Dict[int, int]
    model: str
    intrinsics: Optional[Tuple[float, float, float, float]]
    min_views: int
    inlier_threshold_px: float
    distortion: str = 'none'


@dataclass
class TriangulationReport:
    """The outcome of one ``triangulate_ready`` / ``apply_result``."""

    attempted: int = 0
    determined: int = 0
    views: int = 0
    duration_s: float = 0.0
    error: str = ''
    undetermined: Dict[int, str] = field(default_factory=dict)


@dataclass
class BuilderCounters:
    """Running counts of the views offered to the builder."""

    views_offered: int = 0
    keyframes_added: int = 0
    views_redundant: int = 0
    views_too_few: int = 0
    views_invalid: int = 0
    views_full: int = 0
    triangulations: int = 0
    triangulation_failures: int = 0


def _rotation_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Return the angles (deg) between unit quaternions q_a (k, 4) and q_b (4,)."""
    dot = np.clip(np.abs(q_a @ q_b), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def baseline_angle_deg(point: np.ndarray, centres: np.ndarray) -> float:
    """Return the largest angle (deg) two camera centres subtend at ``point``."""
    rays = np.asarray(centres, dtype=float) - np.asarray(point, dtype=float)
    norms = np.linalg.norm(rays, axis=1)
    rays = rays[norms > 1e-12] / norms[norms > 1e-12, None]
    if len(rays) < 2:
        return 0.0
    cosines = np.clip(rays @ rays.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cosines.min())))


def _farthest_subset(directions: np.ndarray, count: int) -> np.ndarray:
    """Return indices of ``count`` rows spread out (greedy farthest point, Euclidean)."""
    n = len(directions)
    if n <= count:
        return np.arange(n)
    centre = directions.mean(axis=0)
    chosen = [int(np.argmax(np.linalg.norm(directions - centre, axis=1)))]
    distance = np.linalg.norm(directions - directions[chosen[0]], axis=1)
    while len(chosen) < count:
        pick = int(np.argmax(distance))
        chosen.append(pick)
        distance = np.minimum(distance, np.linalg.norm(directions - directions[pick], axis=1))
    return np.array(sorted(chosen))


def _ray_intersection(centres: np.ndarray, directions: np.ndarray) -> Optional[np.ndarray]:
    """Return the least-squares meeting point of rays (None when they are parallel)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in zip(centres, directions):
        projector = np.eye(3) - np.outer(d, d)
        a += projector
        b += projector @ c
    if np.linalg.cond(a) > 1e8:
        return None
    return np.linalg.solve(a, b)


class MapBuilder:
    """Accumulate keyframes with known poses; triangulate landmarks once they are ready."""

    def __init__(self, config: MapBuilderConfig = MapBuilderConfig()):
        """Create an empty builder."""
        self.config = config
        self._lens = config.lens()
        self.keyframes: List[Keyframe] = []
        self.estimates: Dict[int, LandmarkEstimate] = {}
        self.fixed: Dict[int, np.ndarray] = {}
        self.fixed_map: Optional[LandmarkMap] = None
        self.counters = BuilderCounters()
        self._seen: Dict[int, List[int]] = {}
        self._positions = np.zeros((0, 3))
        self._quaternions = np.zeros((0, 4))

    # ---------------------------------------------------------------- inputs
    def set_fixed(self, landmark_map: Optional[LandmarkMap]) -> None:
        """Keep ``landmark_map``'s landmarks as given: never moved, always exported."""
        self.fixed_map = landmark_map
        self.fixed = ({} if landmark_map is None else
                      {int(i): np.array(p) for i, p in zip(landmark_map.ids,
                                                           landmark_map.positions)})
        for landmark_id in self.fixed:
            self.estimates.pop(landmark_id, None)

    def add_view(self, stamp_ns: int, rotation: np.ndarray, translation: np.ndarray,
                 ids: Sequence[int], pixels: np.ndarray,
                 sigmas: Optional[np.ndarray] = None) -> AddResult:
        """Offer a view (pose world->camera and its detections); keep it if it adds."""
        self.counters.views_offered += 1
        try:
            keyframe = self._checked(stamp_ns, rotation, translation, ids, pixels, sigmas)
        except MappingError as error:
            self.counters.views_invalid += 1
            return AddResult(False, f'invalid view: {error}')
        if len(keyframe.ids) < self.config.min_landmarks_per_view:
            self.counters.views_too_few += 1
            return AddResult(False, f'sees {len(keyframe.ids)} landmarks; a view needs '
                                    f'{self.config.min_landmarks_per_view}')
        new_ids = [i for i in keyframe.ids.tolist() if i not in self._seen]
        if not new_ids and self.keyframes and not self._moved_enough(keyframe):
            self.counters.views_redundant += 1
            return AddResult(False, 'redundant: near an existing keyframe, no new landmark')
        if len(self.keyframes) >= self.config.max_keyframes:
            self.counters.views_full += 1
            return AddResult(False, f'keyframe limit {self.config.max_keyframes} reached')
        self._append(keyframe)
        self.counters.keyframes_added += 1
        return AddResult(True, 'new landmarks' if new_ids else 'moved')

    def _checked(self, stamp_ns, rotation, translation, ids, pixels, sigmas) -> Keyframe:
        rotation = np.asarray(rotation, dtype=float)
        translation = np.asarray(translation, dtype=float).reshape(-1)
        ids = np.asarray(ids).reshape(-1)
        pixels = np.asarray(pixels, dtype=float)
        if rotation.shape != (3, 3) or translation.shape != (3,):
            raise MappingError('rotation must be 3x3 and translation (3,)')
        if not (np.isfinite(rotation).all() and np.isfinite(translation).all()):
            raise MappingError('the pose holds NaN or infinity')
        if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6) or \
                np.linalg.det(rotation) < 0:
            raise MappingError('rotation is not a rotation matrix')
        if ids.size and ids.dtype.kind not in 'iu':
            raise MappingError('ids must be integers')
        if pixels.shape != (len(ids), 2):
            raise MappingError(f'pixels must be ({len(ids)}, 2); got {pixels.shape}')
        keep = np.isfinite(pixels).all(axis=1) & (ids >= 0)
        if sigmas is not None:
            sigmas = np.asarray(sigmas, dtype=float).reshape(-1)
            if sigmas.shape != (len(ids),):
                raise MappingError('sigmas must be one value per landmark')
            keep &= np.isfinite(sigmas) & (sigmas > 0)
        ids = ids.astype(np.int64)
        if self._lens is not None and np.any(keep):
            pixels = pixels.copy()
            pixels[keep] = self._lens.undistort(pixels[keep])
        # An id seen twice in one view is ambiguous: drop every copy of it.
        values, counts = np.unique(ids, return_counts=True)
        keep &= ~np.isin(ids, values[counts > 1])
        return Keyframe(int(stamp_ns), rotation, translation, ids[keep].copy(),
                        pixels[keep].copy(), None if sigmas is None else sigmas[keep].copy())

    def _moved_enough(self, keyframe: Keyframe) -> bool:
        distance = np.linalg.norm(self._positions - keyframe.position, axis=1)
        angle = _rotation_angle_deg(self._quaternions, rotation_to_quaternion(keyframe.rotation))
        near = ((distance < self.config.keyframe_min_translation_m)
                & (angle < self.config.keyframe_min_rotation_deg))
        return not near.any()

    def _append(self, keyframe: Keyframe) -> None:
        index = len(self.keyframes)
        self.keyframes.append(keyframe)
        for landmark_id in keyframe.ids.tolist():
            self._seen.setdefault(landmark_id, []).append(index)
        self._positions = np.vstack((self._positions, keyframe.position))
        self._quaternions = np.vstack((self._quaternions,
                                       rotation_to_quaternion(keyframe.rotation)))

    # ------------------------------------------------------------- readiness
    @property
    def landmarks_seen(self) -> int:
        """Return the number of distinct landmarks any keyframe saw."""
        return len(self._seen)

    def seen_count(self, landmark_id: int) -> int:
        """Return the number of keyframes that saw the landmark."""
        return len(self._seen.get(int(landmark_id), ()))

    def readiness(self, landmark_id: int) -> Tuple[bool, str]:
        """Return (ready to triangulate, why not)."""
        landmark_id = int(landmark_id)
        if landmark_id in self.fixed:
            return False, 'fixed (known map)'
        seen = self._seen.get(landmark_id, [])
        if len(seen) < self.config.min_views:
            return False, f'seen in {len(seen)} keyframes; needs {self.config.min_views}'
        point = self._provisional_position(landmark_id)
        if point is not None:
            baseline = baseline_angle_deg(point, self._positions[seen])
            if baseline < self.config.min_baseline_deg:
                return False, (f'baseline {baseline:.1f} deg < {self.config.min_baseline_deg:g}'
                               ' deg: move the camera more')
        return True, ''

    def _provisional_position(self, landmark_id: int) -> Optional[np.ndarray]:
        """Return the last estimate, else rays meeting with estimated internals, else None."""
        estimate = self.estimates.get(landmark_id)
        if estimate is not None and np.isfinite(estimate.position).all():
            return estimate.position
        centres, directions = [], []
        for index in self._seen.get(landmark_id, []):
            keyframe = self.keyframes[index]
            internals = self._nearest_internals(index)
            if internals is None:
                return None
            fx, fy, u0, v0 = internals
            u, v = keyframe.pixels[int(np.flatnonzero(keyframe.ids == landmark_id)[0])]
            ray = keyframe.rotation.T @ np.array([(u - u0) / fx, (v - v0) / fy, 1.0])
            centres.append(keyframe.position)
            directions.append(ray / np.linalg.norm(ray))
        return _ray_intersection(np.array(centres), np.array(directions))

    def _nearest_internals(self, index: int) -> Optional[np.ndarray]:
        """Return the internals of keyframe ``index`` or of the nearest one in time."""
        if self.keyframes[index].intrinsics is not None:
            return self.keyframes[index].intrinsics
        stamp = self.keyframes[index].stamp_ns
        best, gap = None, None
        for keyframe in self.keyframes:
            if keyframe.intrinsics is not None and (
                    gap is None or abs(keyframe.stamp_ns - stamp) < gap):
                best, gap = keyframe.intrinsics, abs(keyframe.stamp_ns - stamp)
        if best is None and self.config.intrinsics is not None:
            return np.asarray(self.config.intrinsics, dtype=float)
        return best

    def ready_ids(self) -> List[int]:
        """Return the landmarks ready to triangulate whose keyframes changed since solved."""
        ready = []
        for landmark_id in sorted(self._seen):
            estimate = self.estimates.get(landmark_id)
            if estimate is not None and estimate.keyframes_seen == self.seen_count(landmark_id):
                continue
            if self.readiness(landmark_id)[0]:
                ready.append(landmark_id)
        return ready

    # ---------------------------------------------------------- triangulation
    def plan_triangulation(self) -> Optional[TriangulationJob]:
        """Return the next bounded solve, or None when nothing is ready and changed."""
        dirty = self.ready_ids()
        if not dirty:
            return None
        # Landmarks never estimated first, then those with the most new keyframes; the
        # other ready landmarks go along as support: with free internals every view
        # needs several points, so a few dirty landmarks alone would be ill-posed.
        dirty.sort(key=lambda i: (i in self.estimates, -(self.seen_count(i) - (
            self.estimates[i].keyframes_seen if i in self.estimates else 0))))
        dirty_set = set(dirty)
        support = [i for i, e in sorted(self.estimates.items())
                   if np.isfinite(e.position).all() and i not in dirty_set
                   and i not in self.fixed and self.seen_count(i) >= self.config.min_views]
        ready = sorted((dirty + support)[:self.config.max_landmarks_per_call])
        # Views: the most spread keyframes (centre and viewing direction) among those
        # that see a landmark of the job, at most max_views_per_call of them.
        ready_set = set(ready)
        candidates = sorted({k for i in ready for k in self._seen[i]})
        axes = np.array([self.keyframes[k].rotation[2] for k in candidates])
        features = np.hstack((self._positions[candidates], axes))
        chosen = [candidates[j] for j in
                  _farthest_subset(features, self.config.max_views_per_call)]
        # Per landmark: its most spread max_views_per_landmark of the chosen views.
        keep: Dict[int, set] = {}
        chosen_set = set(chosen)
        for landmark_id in ready:
            seen = np.array([k for k in self._seen[landmark_id] if k in chosen_set])
            point = self._provisional_position(landmark_id)
            if point is not None:
                rays = self._positions[seen] - point
                spread = rays / np.maximum(np.linalg.norm(rays, axis=1), 1e-12)[:, None]
            else:
                spread = self._positions[seen]
            picked = seen[_farthest_subset(spread, self.config.max_views_per_landmark)]
            for index in picked.tolist():
                keep.setdefault(index, set()).add(landmark_id)
        views, used = [], []
        for index in chosen:
            keyframe = self.keyframes[index]
            wanted = keep.get(index, set()) | set(self.fixed)
            mask = np.array([i in wanted for i in keyframe.ids.tolist()], dtype=bool)
            if not mask.any() or not (set(keyframe.ids[mask].tolist()) & ready_set):
                continue
            views.append(View(keyframe.rotation, keyframe.translation, keyframe.ids[mask],
                              keyframe.pixels[mask],
                              None if keyframe.sigmas is None else keyframe.sigmas[mask]))
            used.append(index)
        if any(v.sigmas is None for v in views):
            views = [View(v.rotation, v.translation, v.ids, v.pixels, None) for v in views]
        return TriangulationJob(
            views=tuple(views), keyframe_indices=tuple(used), landmark_ids=tuple(ready),
            seen_counts={i: self.seen_count(i) for i in ready}, model=self.config.model,
            intrinsics=self.config.intrinsics, min_views=self.config.min_views,
            inlier_threshold_px=self.config.inlier_threshold_px,
            distortion=self.config.distortion)

    def apply_result(self, job: TriangulationJob, result: Optional[StructureResult],
                     error: str = '', duration_s: float = 0.0) -> TriangulationReport:
        """Store the estimates of a solved job (fixed landmarks are never changed)."""
        report = TriangulationReport(attempted=len(job.landmark_ids), views=len(job.views),
                                     duration_s=duration_s, error=error)
        self.counters.triangulations += 1
        if result is None:
            self.counters.triangulation_failures += 1
            for landmark_id in job.landmark_ids:
                previous = self.estimates.get(landmark_id)
                if previous is not None:
                    previous.keyframes_seen = job.seen_counts[landmark_id]
                    previous.reason = f'last solve failed: {error}'
                report.undetermined[landmark_id] = error
            self._remember_failure(job, error)
            return report
        for k, index in enumerate(job.keyframe_indices):
            internals = result.intrinsics[k]
            if internals is not None and index < len(self.keyframes):
                self.keyframes[index].intrinsics = internals.as_array()
        for landmark_id in job.landmark_ids:
            seen_count = job.seen_counts[landmark_id]
            if landmark_id not in result.positions:
                reason = result.undetermined.get(landmark_id, 'not solved')
                report.undetermined[landmark_id] = reason
                previous = self.estimates.get(landmark_id)
                if previous is not None:
                    previous.keyframes_seen = seen_count
                    previous.reason = f'last solve: {reason}'
                else:
                    self._remember_failure(job, reason, [landmark_id])
                continue
            position = np.asarray(result.positions[landmark_id], dtype=float)
            covariance = np.asarray(result.covariances[landmark_id], dtype=float)
            centres = np.array([self.keyframes[i].position for k, i in
                                enumerate(job.keyframe_indices)
                                if landmark_id in set(job.views[k].ids.tolist())])
            baseline = baseline_angle_deg(position, centres)
            sigma = (float(np.sqrt(max(np.linalg.eigvalsh(covariance).max(), 0.0)))
                     if np.isfinite(covariance).all() else math.inf)
            reason = ''
            if baseline < self.config.min_baseline_deg:
                reason = f'baseline {baseline:.1f} deg < {self.config.min_baseline_deg:g} deg'
            elif sigma > self.config.max_position_sigma_m:
                reason = (f'position sigma {sigma:.3f} m > '
                          f'{self.config.max_position_sigma_m:g} m')
            ok = not reason
            self.estimates[landmark_id] = LandmarkEstimate(
                position, covariance, baseline, len(centres), seen_count, ok, reason)
            if ok:
                report.determined += 1
            else:
                report.undetermined[landmark_id] = reason
        return report

    def _remember_failure(self, job: TriangulationJob, reason: str,
                          ids: Optional[Sequence[int]] = None) -> None:
        """Record a landmark that could not be solved, so it waits for new keyframes."""
        for landmark_id in (job.landmark_ids if ids is None else ids):
            if landmark_id not in self.estimates:
                self.estimates[landmark_id] = LandmarkEstimate(
                    np.full(3, np.nan), np.full((3, 3), np.nan), 0.0, 0,
                    job.seen_counts[landmark_id], False, reason)

    def triangulate_ready(self) -> TriangulationReport:
        """Plan, solve and apply one bounded triangulation of the ready landmarks."""
        job = self.plan_triangulation()
        if job is None:
            return TriangulationReport()
        result, error, duration = solve_job(job)
        return self.apply_result(job, result, error, duration)

    # ----------------------------------------------------------------- output
    def determined(self) -> Dict[int, LandmarkEstimate]:
        """Return the exported estimates: determined, finite, not fixed."""
        return {i: e for i, e in sorted(self.estimates.items())
                if e.determined and i not in self.fixed and np.isfinite(e.position).all()}

    def to_landmark_map(self, frame_id: str = 'map') -> LandmarkMap:
        """Return the determined landmarks plus the fixed ones (unchanged) as a map."""
        estimated = self.determined()
        ids = list(estimated) + list(self.fixed)
        positions = [e.position for e in estimated.values()] + list(self.fixed.values())
        tags = self.fixed_map.tags if self.fixed_map is not None else ()
        return LandmarkMap(np.asarray(ids, dtype=np.int64),
                           np.asarray(positions, dtype=float).reshape(-1, 3),
                           frame_id=frame_id, tags=tags)

    # ------------------------------------------------------------ persistence
    def state_arrays(self) -> Dict[str, np.ndarray]:
        """Return the builder's state as named arrays (what ``save_state`` writes)."""
        keyframes = self.keyframes
        lengths = np.array([len(k.ids) for k in keyframes], dtype=np.int64)
        offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)

        def stack(values, shape):
            if not values:
                return np.zeros(tuple(0 if n < 0 else n for n in shape))
            return np.concatenate(values).reshape(shape)
        estimates = sorted(self.estimates.items())
        fixed = sorted(self.fixed.items())
        counters = json.dumps(asdict(self.counters))
        return {
            'version': np.array(STATE_VERSION),
            'config': np.array(json.dumps(asdict(self.config))),
            'counters': np.array(counters),
            'kf_stamps': np.array([k.stamp_ns for k in keyframes], dtype=np.int64),
            'kf_rotations': stack([k.rotation.reshape(-1) for k in keyframes], (-1, 3, 3)),
            'kf_translations': stack([k.translation for k in keyframes], (-1, 3)),
            'kf_offsets': offsets,
            'kf_has_sigmas': np.array([k.sigmas is not None for k in keyframes], dtype=bool),
            'kf_intrinsics': stack([k.intrinsics if k.intrinsics is not None
                                    else np.full(4, np.nan) for k in keyframes], (-1, 4)),
            'obs_ids': stack([k.ids for k in keyframes], (-1,)).astype(np.int64),
            'obs_pixels': stack([k.pixels.reshape(-1) for k in keyframes], (-1, 2)),
            'obs_sigmas': stack([np.full(len(k.ids), np.nan) if k.sigmas is None
                                 else k.sigmas for k in keyframes], (-1,)),
            'est_ids': np.array([i for i, _ in estimates], dtype=np.int64),
            'est_positions': stack([e.position for _, e in estimates], (-1, 3)),
            'est_covariances': stack([e.covariance.reshape(-1) for _, e in estimates],
                                     (-1, 3, 3)),
            'est_baselines': np.array([e.baseline_deg for _, e in estimates], dtype=float),
            'est_views_used': np.array([e.views_used for _, e in estimates], dtype=np.int64),
            'est_keyframes_seen': np.array([e.keyframes_seen for _, e in estimates],
                                           dtype=np.int64),
            'est_determined': np.array([e.determined for _, e in estimates], dtype=bool),
            'est_reasons': np.array([e.reason for _, e in estimates], dtype=str),
            'fixed_ids': np.array([i for i, _ in fixed], dtype=np.int64),
            'fixed_positions': stack([p for _, p in fixed], (-1, 3)),
        }

    def save_state(self, path: str) -> None:
        """Write the state to ``path`` (npz) atomically: temp file, fsync, os.replace."""
        write_state(path, self.state_arrays())

    def load_state(self, path: str, *, keep_config: bool = True) -> None:
        """
        Replace the keyframes, estimates and fixed landmarks with those saved at ``path``.

        The builder keeps its own config unless ``keep_config`` is False. Raise
        MappingError when the file is not a state file of this version.
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in data.files}
        except (OSError, ValueError, EOFError) as error:
            raise MappingError(f'{path}: not a readable state file: {error}') from None
        try:
            self._restore(arrays, keep_config)
        except (KeyError, ValueError, TypeError, IndexError) as error:
            raise MappingError(f'{path}: invalid state file: {error}') from None

    def _restore(self, arrays: Dict[str, np.ndarray], keep_config: bool) -> None:
        version = int(arrays['version'])
        if version != STATE_VERSION:
            raise ValueError(f'version {version}; this build reads {STATE_VERSION}')
        config = self.config
        if not keep_config:
            saved = json.loads(str(arrays['config']))
            if saved.get('intrinsics') is not None:
                saved['intrinsics'] = tuple(saved['intrinsics'])
            saved['distortion_coefficients'] = tuple(saved.get('distortion_coefficients', ()))
            config = MapBuilderConfig(**saved)
        restored = MapBuilder(config)
        offsets = arrays['kf_offsets']
        for k, stamp in enumerate(arrays['kf_stamps'].tolist()):
            rows = slice(int(offsets[k]), int(offsets[k + 1]))
            intrinsics = arrays['kf_intrinsics'][k]
            restored._append(Keyframe(
                int(stamp), arrays['kf_rotations'][k].copy(),
                arrays['kf_translations'][k].copy(), arrays['obs_ids'][rows].copy(),
                arrays['obs_pixels'][rows].copy(),
                arrays['obs_sigmas'][rows].copy() if arrays['kf_has_sigmas'][k] else None,
                intrinsics.copy() if np.isfinite(intrinsics).all() else None))
        for k, landmark_id in enumerate(arrays['est_ids'].tolist()):
            restored.estimates[int(landmark_id)] = LandmarkEstimate(
                arrays['est_positions'][k].copy(), arrays['est_covariances'][k].copy(),
                float(arrays['est_baselines'][k]), int(arrays['est_views_used'][k]),
                int(arrays['est_keyframes_seen'][k]), bool(arrays['est_determined'][k]),
                str(arrays['est_reasons'][k]))
        fixed_ids = arrays['fixed_ids']
        if len(fixed_ids):
            restored.set_fixed(LandmarkMap(fixed_ids, arrays['fixed_positions']))
        restored.counters = BuilderCounters(**json.loads(str(arrays['counters'])))
        self.__dict__.update(restored.__dict__)


def solve_job(job: TriangulationJob) -> Tuple[Optional[StructureResult], str, float]:
    """Run ``core.structure.triangulate`` on a job: (result or None, error, seconds)."""
    started = time.monotonic()
    intrinsics = None if job.intrinsics is None else Intrinsics(*job.intrinsics)
    try:
        result = triangulate(list(job.views), model=job.model, intrinsics=intrinsics,
                             min_views=job.min_views,
                             inlier_threshold_px=job.inlier_threshold_px,
                             distortion=job.distortion)
    except (LocalizationError, np.linalg.LinAlgError) as error:
        return None, f'{type(error).__name__}: {error}', time.monotonic() - started
    return result, '', time.monotonic() - started


def write_state(path: str, arrays: Dict[str, np.ndarray]) -> None:
    """
    Write ``MapBuilder.state_arrays()`` to ``path`` (npz) atomically.

    Temp file in the same directory, fsync, os.replace, fsync of the directory: a reader
    (or a restart after a crash) sees the previous complete file or the new one.
    """
    with atomic_write(path, binary=True) as stream:
        np.savez(stream, **arrays)
