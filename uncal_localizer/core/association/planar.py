"""
Planar-motion hypotheses for the cold start: two detections and two landmarks, no group.

With the camera on a known mount of a ground robot (height, pitch and roll known) and, for
the rough pose, square pixels and the principal point at the image centre, a camera has
four unknowns: x, y, yaw and the focal length f. For a given f each detection is a ray of
known direction in the robot's (yaw-free) frame; a landmark of known height z on that ray
lies at the horizontal distance rho = (z - h) / tan(elevation) from the camera (h its
height), in the ray's azimuth. Two detections (i, j) imaging two landmarks (A, B) place
both in the robot frame, and the horizontal distance between them must be the map's:

    g(f) = |P_iA(f) - P_jB(f)| - |A_xy - B_xy| = 0,

one equation for f (two pairs, four unknowns: the minimal problem). Its roots are found on
a geometric grid of focal lengths (FOCAL_GRID, sign changes of g, interpolated in log f);
each root gives the yaw (the direction A -> B in the world and in the robot frame) and x, y.

What is enumerated: image pairs (a detection and its IMAGE_PAIR_NEIGHBOURS nearest
detections) against landmark pairs (a landmark and its LANDMARK_PAIR_NEIGHBOURS nearest in
3-D: landmarks near in space are seen together), both assignments. Unlike the five-point
groups of the index this needs no complete co-visible group of five and no invariant key
gate: a frame in which one true pair is near in the image and in the map is hypothesised.
The mount prunes: the landmark must lie on the side of the camera's height the ray points
to, between MIN_RANGE_M and MAX_RANGE_SHARE x the map's horizontal extent away.

Hypotheses are returned as rough cameras; the caller ranks them by rough support and
verifies them with the same checker as the five-point hypotheses.
"""

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

IMAGE_PAIR_NEIGHBOURS = 4
LANDMARK_PAIR_NEIGHBOURS = 10
# Focal lengths (x image diagonal) at which g is evaluated: 0.3..2.4 diagonals, 10 % apart.
FOCAL_GRID = tuple(0.3 * 1.1 ** k for k in range(23))
MIN_RANGE_M = 0.3
# ... and at most this many times the diagonal of the map's horizontal bounding box (+1 m).
MAX_RANGE_SHARE = 2.0
ROOT_ITERATIONS = 2  # regula falsi steps refining each root inside its grid bracket
# Image pairs closer than this (x image diagonal) fix the focal length too loosely.
MIN_PAIR_SEPARATION = 0.03


@dataclass(frozen=True)
class PairHypotheses:
    """Rough planar cameras, one per (detection pair, landmark pair) and root of g."""

    detections: np.ndarray  # (h,) row of the detection pairs: i, j
    landmarks: np.ndarray  # (h,) row of the landmark pairs: A, B
    focal: np.ndarray  # (h,) px
    rotation: np.ndarray  # (h, 3, 3) world -> camera
    translation: np.ndarray  # (h, 3)
    bracket: np.ndarray  # (h, 4) log f and g at the grid bracket's ends: lo, hi, g_lo, g_hi

    def subset(self, rows) -> 'PairHypotheses':
        """Return the hypotheses ``rows`` (indices or a mask)."""
        return PairHypotheses(self.detections[rows], self.landmarks[rows], self.focal[rows],
                              self.rotation[rows], self.translation[rows], self.bracket[rows])

    def __len__(self) -> int:
        """Return the number of hypotheses."""
        return len(self.focal)


def landmark_pairs(positions: np.ndarray, neighbours: int = LANDMARK_PAIR_NEIGHBOURS
                   ) -> np.ndarray:
    """Return (p, 2) ordered map rows (A, B): B among A's ``neighbours`` nearest in 3-D."""
    m = len(positions)
    k = min(neighbours + 1, m)
    if k < 2:
        return np.zeros((0, 2), np.int64)
    _, near = cKDTree(positions).query(positions, k=k)
    near = np.asarray(near, dtype=np.int64).reshape(m, k)[:, 1:]
    first = np.repeat(np.arange(m), k - 1)
    return np.column_stack((first, near.reshape(-1)))


def image_pairs(pixels: np.ndarray, diagonal: float,
                neighbours: int = IMAGE_PAIR_NEIGHBOURS) -> np.ndarray:
    """Return (q, 2) unordered detection rows (i < j): j among i's nearest (or i among j's)."""
    n = len(pixels)
    k = min(neighbours + 1, n)
    if k < 2:
        return np.zeros((0, 2), np.int64)
    dist, near = cKDTree(pixels).query(pixels, k=k)
    first = np.repeat(np.arange(n), k - 1)
    second = np.asarray(near, dtype=np.int64)[:, 1:].reshape(-1)
    far = np.asarray(dist)[:, 1:].reshape(-1) >= MIN_PAIR_SEPARATION * diagonal
    pairs = np.sort(np.column_stack((first, second))[far], axis=1)
    return np.unique(pairs, axis=0)


def _rays(pixels: np.ndarray, mount: np.ndarray, centre: tuple, focal: np.ndarray) -> tuple:
    """Return per (f, detection): azimuth and tan(elevation) of the ray in the robot frame."""
    offset = pixels - np.asarray(centre)  # (n, 2)
    d_c = np.concatenate((offset[None, :, :] / focal[:, None, None],
                          np.ones((len(focal), len(pixels), 1))), axis=2)  # (k, n, 3)
    d_b = d_c @ mount[:3, :3].T
    horizontal = np.hypot(d_b[:, :, 0], d_b[:, :, 1])
    return np.arctan2(d_b[:, :, 1], d_b[:, :, 0]), d_b[:, :, 2] / horizontal


def pair_hypotheses(pixels: np.ndarray, positions: np.ndarray, mount: np.ndarray,
                    centre: tuple, diagonal: float, pairs: np.ndarray,
                    detection_pairs: np.ndarray, rows=None,
                    iterations: int = ROOT_ITERATIONS) -> PairHypotheses:
    """
    Return the rough cameras of every (detection pair, landmark pair) whose g has a root.

    ``pairs`` (p, 2) ordered landmark rows (``landmark_pairs``), ``detection_pairs``
    (q, 2) detection rows (``image_pairs``; ``rows``: only these of them, default all);
    ``mount`` the 4x4 T_base_camera. ``iterations``: regula falsi steps per root (0: the
    grid's linear interpolation; ``refine_roots`` can refine later, on fewer hypotheses).
    """
    rows = np.arange(len(detection_pairs)) if rows is None else np.asarray(rows, np.int64)
    focal = diagonal * np.asarray(FOCAL_GRID)
    log_focal = np.log(focal)
    azimuth, slope = _rays(pixels, mount, centre, focal)  # (k, n)
    height = float(mount[2, 3])
    rise = positions[:, 2] - height  # (m,)
    extent = MAX_RANGE_SHARE * float(np.hypot(*np.ptp(positions[:, :2], axis=0))) + 1.0
    lm_a, lm_b = pairs[:, 0], pairs[:, 1]
    distance = np.linalg.norm(positions[lm_a, :2] - positions[lm_b, :2], axis=1)  # (p,)
    rise_a, rise_b = rise[lm_a], rise[lm_b]
    out_det, out_lm, out_f = [], [], []
    with np.errstate(divide='ignore', invalid='ignore'):
        inverse = 1.0 / slope  # (k, n)
    # Per (detection, landmark): in range at some focal length of the grid (the ray points
    # to the landmark's side of the camera's height, not too near, not beyond the map).
    rho = rise[None, None, :] * inverse[:, :, None]  # (k, n, m)
    reachable = ((rho > MIN_RANGE_M) & (rho < extent)).any(axis=0)  # (n, m)
    # The per-pair work in float32 (the roots are refined by interpolation only).
    rise_a32, rise_b32 = rise_a.astype(np.float32), rise_b.astype(np.float32)
    distance32 = distance.astype(np.float32)
    inverse32 = np.nan_to_num(inverse, nan=0.0, posinf=0.0, neginf=0.0).astype(np.float32)
    for number, (i, j) in zip(rows.tolist(), detection_pairs[rows].tolist()):
        # Both assignments: (i -> A, j -> B) and (i -> B, j -> A) via the ordered pairs.
        candidates = np.flatnonzero(reachable[i, lm_a] & reachable[j, lm_b])
        if not len(candidates):
            continue
        cos_delta = np.cos(azimuth[:, i] - azimuth[:, j]).astype(np.float32)  # (k,)
        rho_a = rise_a32[candidates, None] * inverse32[None, :, i]  # (c, k)
        rho_b = rise_b32[candidates, None] * inverse32[None, :, j]
        valid = ((rho_a > MIN_RANGE_M) & (rho_a < extent) & (rho_b > MIN_RANGE_M)
                 & (rho_b < extent))
        g = rho_a * rho_a + rho_b * rho_b - np.float32(2.0) * rho_a * rho_b * cos_delta[None, :]
        g = np.sqrt(np.maximum(g, np.float32(0.0))) - distance32[candidates, None]
        g[~valid] = np.nan
        change = (g[:, :-1] * g[:, 1:]) < 0.0  # nan compares False
        row, k = np.nonzero(change)
        if not len(row):
            continue
        row_p = candidates[row]
        bracket = np.column_stack((log_focal[k], log_focal[k + 1], g[row, k], g[row, k + 1]))
        out_det.append(np.full(len(row), number, dtype=np.int64))
        out_lm.append(row_p)
        out_f.append(bracket)
    if not out_f:
        empty = np.zeros(0, np.int64)
        return PairHypotheses(empty, empty, np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3)),
                              np.zeros((0, 4)))
    det = np.concatenate(out_det)
    lm = np.concatenate(out_lm)
    bracket = np.concatenate(out_f).astype(float)
    return _solved(pixels, positions, mount, centre, pairs, detection_pairs, det, lm, bracket,
                   iterations)


def refine_roots(hypotheses: PairHypotheses, pixels: np.ndarray, positions: np.ndarray,
                 mount: np.ndarray, centre: tuple, pairs: np.ndarray,
                 detection_pairs: np.ndarray, iterations: int = ROOT_ITERATIONS
                 ) -> PairHypotheses:
    """Return ``hypotheses`` with their roots refined by ``iterations`` regula falsi steps."""
    return _solved(pixels, positions, mount, centre, pairs, detection_pairs,
                   hypotheses.detections, hypotheses.landmarks, hypotheses.bracket, iterations)


def _solved(pixels, positions, mount, centre, pairs, detection_pairs, det, lm, bracket,
            iterations) -> PairHypotheses:
    """Return the hypotheses of the brackets with their roots and cameras."""
    det_rows, lm_rows = detection_pairs[det], pairs[lm]
    low, high, g_low, g_high = bracket.T
    log_f = _bracketed_root(pixels, positions, mount, centre, det_rows, lm_rows, low, high,
                            g_low, g_high, iterations)
    f = np.exp(log_f)
    rotation, translation = _cameras(pixels, positions, mount, centre, det_rows, lm_rows, f)
    return PairHypotheses(det, lm, f, rotation, translation, bracket)


def _robot_points(pixels, positions, mount, centre, det, lm, f) -> np.ndarray:
    """Return (h, 2, 2) the horizontal robot-frame offsets of the pairs' landmarks at f."""
    offset = pixels[det] - np.asarray(centre)  # (h, 2, 2)
    d_c = np.concatenate((offset / f[:, None, None], np.ones(det.shape + (1,))), axis=2)
    d_b = d_c @ mount[:3, :3].T  # (h, 2, 3)
    horizontal = np.hypot(d_b[:, :, 0], d_b[:, :, 1])
    with np.errstate(divide='ignore', invalid='ignore'):
        rho = (positions[lm, 2] - float(mount[2, 3])) * horizontal / d_b[:, :, 2]  # (h, 2)
    return rho[:, :, None] * d_b[:, :, :2] / horizontal[:, :, None]


def _bracketed_root(pixels, positions, mount, centre, det, lm, low, high, g_low, g_high,
                    iterations: int = ROOT_ITERATIONS) -> np.ndarray:
    """
    Return log f of the root of g in each bracket [low, high] (regula falsi, vectorized).

    ``det`` (h, 2) the detection pairs, ``lm`` (h, 2) the landmark pairs, ``g_low`` and
    ``g_high`` of opposite signs.
    """
    distance = np.linalg.norm(positions[lm[:, 0], :2] - positions[lm[:, 1], :2], axis=1)
    for _ in range(iterations):
        mid = low + g_low / (g_low - g_high) * (high - low)
        robot = _robot_points(pixels, positions, mount, centre, det, lm, np.exp(mid))
        g_mid = np.linalg.norm(robot[:, 0] - robot[:, 1], axis=1) - distance
        ok = np.isfinite(g_mid)
        same = ok & (np.sign(g_mid) == np.sign(g_low))
        low, g_low = np.where(same, mid, low), np.where(same, g_mid, g_low)
        other = ok & ~same
        high, g_high = np.where(other, mid, high), np.where(other, g_mid, g_high)
    return low + g_low / (g_low - g_high) * (high - low)


def _cameras(pixels, positions, mount, centre, det, lm, f) -> tuple:
    """Return the world -> camera (rotation, translation) of each pair hypothesis at f."""
    height = float(mount[2, 3])
    robot = _robot_points(pixels, positions, mount, centre, det, lm, f)  # P_A, P_B
    world = positions[lm, :2]  # (h, 2, 2)
    dw, dr = world[:, 1] - world[:, 0], robot[:, 1] - robot[:, 0]
    yaw = np.arctan2(dw[:, 1], dw[:, 0]) - np.arctan2(dr[:, 1], dr[:, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    # Camera centre: A_xy - Rz(yaw) P_A, at the mount's height.
    pa = robot[:, 0]
    camera_xy = world[:, 0] - np.column_stack((c * pa[:, 0] - s * pa[:, 1],
                                               s * pa[:, 0] + c * pa[:, 1]))
    rz_t = np.zeros((len(f), 3, 3))  # Rz(-yaw)
    rz_t[:, 0, 0], rz_t[:, 0, 1], rz_t[:, 1, 0], rz_t[:, 1, 1] = c, s, -s, c
    rz_t[:, 2, 2] = 1.0
    rotation = mount[:3, :3].T[None, :, :] @ rz_t
    centre_world = np.column_stack((camera_xy, np.full(len(f), height)))
    translation = -np.einsum('hij,hj->hi', rotation, centre_world)
    return rotation, translation
