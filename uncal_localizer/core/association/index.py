"""
The off-line invariants database of a map (the paper's Sec. 5), for coplanar groups.

What is stored and why: a map of anonymous landmarks in general 3-D position has no
single-view invariant at all (no function of one image of general 3-D points is
independent of the camera), so only coplanar groups give keys that hold for any pose
*and* any internals: the two five-point projective invariants (``five_point``). The
builder therefore

1. finds the planes the landmarks lie on (greedy seeded RANSAC, ``plane_tolerance``
   metres; walls, ceilings, floors - where reflectors and lights are);
2. forms the co-visible groups of each plane: a landmark and 4 of its ``neighbours``
   nearest landmarks on that plane (near in space is seen together and near in the image;
   C(neighbours, 4) groups per landmark, so memory is linear in M);
3. stores per group its five landmark indices in one hull-consistent order, its plane and
   its features, in one KD-tree per hull size.

``map_digest`` hashes ids and positions, so a stale index (map changed) is detectable.
Landmarks on no plane of at least five are not indexed (they still verify a pose).
"""

from dataclasses import dataclass, field
from hashlib import sha256
import time
from typing import Dict, List, Optional, Tuple

import numpy as np
from scipy.spatial import cKDTree

from .five_point import features, invariants, neighbour_groups, ordered_groups, vertex_keys

DEFAULT_NEIGHBOURS = 8
MIN_PLANE_POINTS = 5
# Landmarks ranked by a hypothesis' rough pose: the group's nearest in 3-D (co-visible
# with it), so ranking a hypothesis costs the same at M = 100 and M = 1,000.
NEARBY_LANDMARKS = 48


@dataclass(frozen=True, eq=False)
class Plane:
    """Landmarks on one plane: map indices, origin and orthonormal (e1, e2, normal)."""

    members: np.ndarray
    origin: np.ndarray
    basis: np.ndarray  # rows e1, e2, n with e1 x e2 = n

    def coordinates(self, points: np.ndarray) -> np.ndarray:
        """Return the (k, 2) plane coordinates of world points."""
        return (np.asarray(points) - self.origin) @ self.basis[:2].T


@dataclass(eq=False)
class InvariantIndex:
    """The invariants database: planes, ordered groups and a KD-tree per hull size."""

    ids: np.ndarray
    positions: np.ndarray
    planes: Tuple[Plane, ...]
    groups: np.ndarray  # (g, 5) map indices in the stored order
    group_plane: np.ndarray  # (g,)
    group_hull: np.ndarray  # (g,)
    group_features: np.ndarray  # (g, 4)
    map_digest: str
    build_seconds: float
    landmark_plane: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    group_coords: np.ndarray = field(default_factory=lambda: np.zeros((0, 5, 2)))
    trees: Dict[int, Tuple[cKDTree, np.ndarray]] = field(default_factory=dict)
    group_nearby: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int32))
    group_keys: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    # Per hull size: the quadratic terms of its stored keys (``quadratic_terms``), so that
    # the Mahalanobis distances of many image keys to all stored keys are one product.
    key_terms: Dict[int, np.ndarray] = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        """Return the memory held by the arrays and trees (trees counted as their data)."""
        total = sum(a.nbytes for a in (self.ids, self.positions, self.groups,
                                       self.group_plane, self.group_hull, self.group_features,
                                       self.group_coords, self.landmark_plane,
                                       self.group_nearby, self.group_keys))
        total += sum(p.members.nbytes + p.origin.nbytes + p.basis.nbytes for p in self.planes)
        for tree, rows in self.trees.values():
            total += 2 * tree.data.nbytes + tree.indices.nbytes + rows.nbytes
        total += sum(terms.nbytes for terms in self.key_terms.values())
        return int(total)

    def query(self, hull: int, keys: np.ndarray, radius) -> List[np.ndarray]:
        """
        Return, per key row, the group numbers of hull size ``hull`` within ``radius``.

        ``keys`` are ordering-free vertex keys (``five_point.vertex_keys``, first ``hull``
        columns used); ``radius`` a scalar or one per row.
        """
        if hull not in self.trees:
            return [np.zeros(0, np.int64) for _ in range(len(keys))]
        tree, rows = self.trees[hull]
        hits = tree.query_ball_point(np.asarray(keys)[:, :hull], r=radius)
        return [rows[np.asarray(h, dtype=np.int64)] for h in hits]

    def build_trees(self) -> None:
        """(Re)build the KD-tree and the quadratic terms of the vertex keys of each hull size."""
        self.trees, self.key_terms = {}, {}
        for hull in np.unique(self.group_hull):
            members = np.flatnonzero(self.group_hull == hull)
            self.trees[int(hull)] = (cKDTree(self.group_keys[members, :int(hull)]), members)
            self.key_terms[int(hull)] = quadratic_terms(self.group_keys[members, :int(hull)])


def quadratic_terms(keys: np.ndarray) -> np.ndarray:
    """
    Return (n, k(k+1)/2 + k + 1) terms of keys (n, k): x_i x_j (i <= j), x_i, 1.

    (x - y)^T A (x - y) is then ``quadratic_terms(x) @ quadratic_coefficients(A, y)``.
    """
    keys = np.asarray(keys, dtype=float)
    upper = np.triu_indices(keys.shape[1])
    return np.column_stack((keys[:, upper[0]] * keys[:, upper[1]], keys,
                            np.ones(len(keys))))


def quadratic_coefficients(inverse: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """
    Return (c, terms) coefficients of (x - y_c)^T A_c (x - y_c) for ``quadratic_terms``.

    ``inverse`` (c, k, k) symmetric A_c, ``centres`` (c, k) y_c.
    """
    k = centres.shape[1]
    upper = np.triu_indices(k)
    quad = inverse[:, upper[0], upper[1]] * np.where(upper[0] == upper[1], 1.0, 2.0)
    linear = -2.0 * np.einsum('cij,cj->ci', inverse, centres)
    constant = np.einsum('ci,cij,cj->c', centres, inverse, centres)
    return np.column_stack((quad, linear, constant))


def nearby_landmarks(positions: np.ndarray, groups: np.ndarray,
                     count: int = NEARBY_LANDMARKS) -> np.ndarray:
    """Return (g, k) int32: per group the k map landmarks nearest its centroid (3-D)."""
    k = min(count, len(positions))
    if not len(groups) or not k:
        return np.zeros((len(groups), k), np.int32)
    _, near = cKDTree(positions).query(positions[groups].mean(axis=1), k=k)
    return np.asarray(near, dtype=np.int32).reshape(len(groups), k)


def map_digest(ids: np.ndarray, positions: np.ndarray) -> str:
    """Return a hex digest of the map's ids and positions (to refuse a stale index)."""
    digest = sha256()
    digest.update(np.ascontiguousarray(ids, dtype='<i8').tobytes())
    digest.update(np.ascontiguousarray(positions, dtype='<f8').tobytes())
    return digest.hexdigest()


def find_planes(positions: np.ndarray, tolerance: float, rng: np.random.Generator,
                min_points: int = MIN_PLANE_POINTS, samples: int = 400) -> List[Plane]:
    """Greedily extract planes holding >= ``min_points`` landmarks (seeded RANSAC)."""
    remaining = np.arange(len(positions))
    planes: List[Plane] = []
    while len(remaining) >= min_points:
        pts = positions[remaining]
        triples = np.array([rng.choice(len(pts), 3, replace=False) for _ in range(samples)])
        a, b, c = pts[triples[:, 0]], pts[triples[:, 1]], pts[triples[:, 2]]
        normals = np.cross(b - a, c - a)
        norms = np.linalg.norm(normals, axis=1)
        ok = norms > 1e-9
        if not ok.any():
            break
        normals = normals[ok] / norms[ok, None]
        offsets = np.einsum('ij,ij->i', normals, a[ok])
        distances = np.abs(pts @ normals.T - offsets)  # (k, s)
        counts = (distances < tolerance).sum(axis=0)
        best = int(np.argmax(counts))
        if counts[best] < min_points:
            break
        inliers = distances[:, best] < tolerance
        members = pts[inliers]
        centre = members.mean(axis=0)
        _, _, vt = np.linalg.svd(members - centre)
        normal = vt[2]
        inliers = np.abs((pts - centre) @ normal) < tolerance
        members = pts[inliers]
        if len(members) < min_points:
            break
        e1 = vt[0]
        e2 = np.cross(normal, e1)
        planes.append(Plane(remaining[inliers], centre, np.vstack((e1, e2, normal))))
        remaining = remaining[~inliers]
    return planes


def build_index(ids, positions, *, neighbours: int = DEFAULT_NEIGHBOURS,
                plane_tolerance: Optional[float] = None, anonymous_ids=None,
                rng: Optional[np.random.Generator] = None) -> InvariantIndex:
    """
    Build the invariants database of a map (``ids`` (m,), ``positions`` (m, 3)).

    ``anonymous_ids`` restricts the indexed landmarks (default: all). ``plane_tolerance``
    defaults to 1e-4 x the map's extent (surveyed planes); raise it for a sloppy survey.
    Raise ValueError on bad input.
    """
    start = time.perf_counter()
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (len(ids), 3) or not np.isfinite(positions).all():
        raise ValueError(f'positions must be finite with shape ({len(ids)}, 3); got '
                         f'{positions.shape}')
    if len(np.unique(ids)) != len(ids):
        raise ValueError('map ids must be unique')
    if neighbours < 4:
        raise ValueError(f'neighbours must be >= 4; got {neighbours}')
    rng = np.random.default_rng(0) if rng is None else rng
    use = np.arange(len(ids)) if anonymous_ids is None else np.flatnonzero(
        np.isin(ids, np.asarray(anonymous_ids, dtype=np.int64)))
    extent = float(np.ptp(positions, axis=0).max()) if len(positions) else 0.0
    tolerance = 1e-4 * max(extent, 1e-9) if plane_tolerance is None else float(plane_tolerance)
    planes = find_planes(positions[use], tolerance, rng) if len(use) >= MIN_PLANE_POINTS else []
    planes = [Plane(use[p.members], p.origin, p.basis) for p in planes]
    all_sizes, all_rows, all_planes = [], [], []
    for number, plane in enumerate(planes):
        coords = plane.coordinates(positions[plane.members])
        groups = neighbour_groups(coords, neighbours)
        sizes, rows, _ = ordered_groups(coords, groups, all_orders=False)
        all_sizes.append(sizes)
        all_rows.append(plane.members[rows])
        all_planes.append(np.full(len(rows), number))
    if all_rows:
        sizes = np.concatenate(all_sizes)
        rows = np.concatenate(all_rows)
        plane_of = np.concatenate(all_planes)
    else:
        sizes, rows, plane_of = np.zeros(0, int), np.zeros((0, 5), np.int64), np.zeros(0, int)
    feats, coords = np.zeros((0, 4)), np.zeros((0, 5, 2))
    if len(rows):
        coords = np.stack([planes[p].coordinates(positions[r]) for p, r in zip(plane_of, rows)])
        feats = features(invariants(coords))
    keys = vertex_keys(coords)[1] if len(rows) else np.zeros((0, 5))
    good = np.isfinite(feats).all(axis=1) if len(rows) else np.zeros(0, bool)
    if len(rows):
        hull_cols = np.arange(5)[None, :] < sizes[:, None]
        good &= np.where(hull_cols, np.isfinite(keys), True).all(axis=1)
    index = InvariantIndex(ids, positions, tuple(planes), rows[good], plane_of[good],
                           sizes[good], feats[good], map_digest(ids, positions), 0.0)
    index.group_coords = coords[good] if len(rows) else coords
    index.group_keys = keys[good] if len(rows) else keys
    index.group_nearby = nearby_landmarks(positions, index.groups)
    index.landmark_plane = np.full(len(ids), -1, dtype=np.int64)
    for number, plane in enumerate(planes):
        index.landmark_plane[plane.members] = number
    index.build_trees()
    index.build_seconds = time.perf_counter() - start
    return index
