"""
Projective invariants of five coplanar points, made independent of the point order.

For five ordered points m_1..m_5 of a plane (homogeneous) with M_ijk = det[m_i m_j m_k],

    I1 = M_431 M_521 / (M_421 M_531),    I2 = M_421 M_532 / (M_432 M_521)

are unchanged by any homography (Hartley & Zisserman, Multiple View Geometry, Sec. 2.5 /
the five-point invariants): every point occurs equally often above and below, so the
homogeneous scales and det H cancel. The image of a plane through any pinhole camera
(whatever fx, fy, u0, v0 and pose) is a homography of it, so I1, I2 of five detections
equal those of the five map landmarks they image: a key that needs neither pose nor
internals - the paper's invariants database (Sec. 5) for coplanar groups.

The order of the detections is unknown. Points in front of a camera lie on one side of
the plane's vanishing line, where the homography preserves convexity, so the convex hull
and its cyclic order survive (up to direction, when the plane is seen from its back).
A group is stored in one hull-consistent order and queried in all of them: 10 orders for
a pentagon, 8 for a quadrilateral with one point inside, 12 for a triangle with two.
Features are (log|I1|, log|I2|) plus the two signs (projective invariants as well).
"""

from itertools import combinations, permutations
from typing import List, Sequence

import numpy as np
from scipy.spatial import cKDTree

# A triple is "collinear" when its triangle area is below this share of the group's
# squared extent: the invariants then divide by ~0 and noise decides them.
MIN_RELATIVE_AREA = 2e-3
SIGN_SEPARATION = 100.0  # feature distance between opposite signs: never matched


def convex_hull_order(points: np.ndarray) -> List[int]:
    """Return the indices of the convex hull of a few 2-D points, counter-clockwise."""
    order = sorted(range(len(points)), key=lambda i: (points[i, 0], points[i, 1]))

    def cross(o: int, a: int, b: int) -> float:
        return float((points[a, 0] - points[o, 0]) * (points[b, 1] - points[o, 1])
                     - (points[a, 1] - points[o, 1]) * (points[b, 0] - points[o, 0]))

    lower: List[int] = []
    for i in order:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], i) <= 0.0:
            lower.pop()
        lower.append(i)
    upper: List[int] = []
    for i in reversed(order):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], i) <= 0.0:
            upper.pop()
        upper.append(i)
    return lower[:-1] + upper[:-1]


def hull_orders(points: np.ndarray, all_orders: bool) -> tuple:
    """
    Return (hull size, orders) of five 2-D points: index 5-tuples consistent with the hull.

    ``all_orders=False`` gives the one stored order (hull counter-clockwise from its first
    vertex, interior points as found); True gives every order a homography can produce.
    """
    hull = convex_hull_order(points)
    size = len(hull)
    inside = [i for i in range(len(points)) if i not in hull]
    if not all_orders:
        return size, [tuple(hull + inside)]
    orders = []
    for start in range(size):
        for step in (1, -1):
            cycle = [hull[(start + step * k) % size] for k in range(size)]
            for rest in permutations(inside):
                orders.append(tuple(cycle + list(rest)))
    return size, orders


def invariants(points: np.ndarray) -> np.ndarray:
    """
    Return (I1, I2) of ordered five-point groups: ``points`` (g, 5, 2) -> (g, 2).

    Groups with a near-collinear triple among those the formulas use get NaN.
    """
    pts = np.asarray(points, dtype=float)
    centred = pts - pts.mean(axis=1, keepdims=True)
    scale2 = np.maximum((centred ** 2).sum(axis=2).mean(axis=1), 1e-300)

    def det(i: int, j: int, k: int) -> np.ndarray:
        a, b, c = centred[:, i - 1], centred[:, j - 1], centred[:, k - 1]
        return ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))

    m431, m521, m421, m531 = det(4, 3, 1), det(5, 2, 1), det(4, 2, 1), det(5, 3, 1)
    m532, m432 = det(5, 3, 2), det(4, 3, 2)
    small = np.min(np.abs(np.stack((m431, m521, m421, m531, m532, m432))), axis=0)
    good = small > MIN_RELATIVE_AREA * scale2
    with np.errstate(divide='ignore', invalid='ignore'):
        out = np.column_stack((m431 * m521 / (m421 * m531), m421 * m532 / (m432 * m521)))
    out[~good] = np.nan
    return out


# The triples of (I1, I2) with their exponents: log|I| = sum of sign x log|M_ijk|.
_TERMS = (((4, 3, 1), 1), ((5, 2, 1), 1), ((4, 2, 1), -1), ((5, 3, 1), -1)), \
    (((4, 2, 1), 1), ((5, 3, 2), 1), ((4, 3, 2), -1), ((5, 2, 1), -1))


def log_jacobian(points: np.ndarray) -> np.ndarray:
    """
    Return d(log|I1|, log|I2|) / d(pixels) of ordered groups: (g, 5, 2) -> (g, 2, 10).

    With M = (p_j - p_i) x (p_k - p_i), d log|M| = dM / M, and dM is linear in the three
    points; the columns are (x1, y1, ..., x5, y5). Used to turn the pixel noise into the
    lookup tolerance of each image group (first-order propagation).
    """
    pts = np.asarray(points, dtype=float)
    out = np.zeros((len(pts), 2, 10))
    for row, terms in enumerate(_TERMS):
        for (i, j, k), sign in terms:
            a, b, c = pts[:, i - 1], pts[:, j - 1], pts[:, k - 1]
            m = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                 - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
            with np.errstate(divide='ignore', invalid='ignore'):
                w = sign / m
            grads = ((i, b[:, 1] - c[:, 1], c[:, 0] - b[:, 0]),
                     (j, c[:, 1] - a[:, 1], a[:, 0] - c[:, 0]),
                     (k, a[:, 1] - b[:, 1], b[:, 0] - a[:, 0]))
            for point, gx, gy in grads:
                out[:, row, 2 * (point - 1)] += w * gx
                out[:, row, 2 * (point - 1) + 1] += w * gy
    return out


def features(values: np.ndarray) -> np.ndarray:
    """Return the (g, 4) lookup features: log|I1|, log|I2| and the signs x SIGN_SEPARATION."""
    values = np.asarray(values, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        logs = np.log(np.abs(values))
    return np.column_stack((logs, SIGN_SEPARATION * np.sign(values)))


def neighbour_groups(points2d: np.ndarray, neighbours: int) -> list:
    """Return the sorted 5-groups of each point with 4 of its ``neighbours`` nearest points."""
    k = min(neighbours, len(points2d) - 1)
    _, near = cKDTree(points2d).query(points2d, k=k + 1)
    groups = set()
    for row in near:
        for rest in combinations(sorted(row[1:].tolist()), 4):
            groups.add(tuple(sorted((int(row[0]),) + rest)))
    return sorted(groups)


def ordered_groups(points2d: np.ndarray, groups: Sequence[Sequence[int]],
                   all_orders: bool) -> tuple:
    """
    Return (hull sizes (r,), ordered index rows (r, 5), group number (r,)) for ``groups``.

    Each group (5 indices into ``points2d``) yields one row (``all_orders=False``) or a
    row per hull-consistent order.
    """
    sizes, rows, owner = [], [], []
    for number, group in enumerate(groups):
        group = np.asarray(group)
        size, orders = hull_orders(points2d[group], all_orders)
        for order in orders:
            sizes.append(size)
            rows.append(group[list(order)])
            owner.append(number)
    if not rows:
        return np.zeros(0, int), np.zeros((0, 5), int), np.zeros(0, int)
    return np.asarray(sizes), np.asarray(rows, dtype=np.int64), np.asarray(owner)


def all_orders(points2d: np.ndarray, groups: np.ndarray) -> tuple:
    """
    Return ``ordered_groups(points2d, groups, all_orders=True)``, vectorized over groups.

    (hull sizes (r,), ordered index rows (r, 5), group number (r,)); the rows of a group
    are consecutive, its orders possibly listed in another sequence. The hull is
    ``_vertex_layout``'s; its cyclic order the hull vertices' angles around the centroid
    of the five points (inside a convex hull). At a cold start the image has thousands of
    groups: one Python call per group cost 0.1 s a frame.
    """
    groups = np.asarray(groups, dtype=np.int64).reshape(-1, 5)
    if not len(groups):
        return np.zeros(0, int), np.zeros((0, 5), np.int64), np.zeros(0, int)
    pts = np.asarray(points2d, dtype=float)[groups]  # (g, 5, 2)
    sizes, vertex, _ = _vertex_layout(pts)
    rel = pts - pts.mean(axis=1, keepdims=True)
    angle = np.arctan2(rel[..., 1], rel[..., 0])
    on_hull = np.zeros((len(pts), 5), dtype=bool)
    group, slot = np.nonzero(vertex >= 0)
    on_hull[group, vertex[group, slot]] = True
    # Hull vertices counter-clockwise (by angle), then the interior points in index order.
    order = np.lexsort((np.where(on_hull, angle, np.arange(5)[None, :]), ~on_hull), axis=1)
    parts = []
    for size in np.unique(sizes):
        size = int(size)
        pick = np.flatnonzero(sizes == size)
        ring = order[pick]  # (p, 5): hull first
        inside = list(permutations(range(size, 5)))
        layouts = [[(start + step * k) % size for k in range(size)] + list(rest)
                   for start in range(size) for step in (1, -1) for rest in inside]
        local = ring[:, layouts]  # (p, o, 5) positions within the group
        parts.append((np.full(local.shape[:2], size), groups[pick][
            np.arange(len(pick))[:, None, None], local], np.broadcast_to(
                pick[:, None], local.shape[:2])))
    sizes_out = np.concatenate([p[0].ravel() for p in parts])
    rows_out = np.concatenate([p[1].reshape(-1, 5) for p in parts])
    owner = np.concatenate([p[2].ravel() for p in parts])
    by_owner = np.argsort(owner, kind='stable')
    return sizes_out[by_owner], rows_out[by_owner], owner[by_owner]


def _vertex_layout(points: np.ndarray) -> tuple:
    """
    Return (hull size (g,), vertex (g, 5), others (g, 5, 4)) of five-point groups.

    Per hull vertex (the first ``size`` columns; the rest -1), the other four points in
    angular order as seen from it (all lie in a half-plane: it is a hull vertex). Point i
    is a hull vertex when some line through it and another point has the remaining
    three strictly on one side.
    """
    pts = np.asarray(points, dtype=float)
    count = len(pts)
    pairs = [(i, j) for i in range(5) for j in range(5) if i != j]
    on_hull = np.zeros((count, 5), dtype=bool)
    for i, j in pairs:
        rest = [k for k in range(5) if k not in (i, j)]
        edge = pts[:, j] - pts[:, i]
        rel = pts[:, rest] - pts[:, i, None]
        side = edge[:, None, 0] * rel[:, :, 1] - edge[:, None, 1] * rel[:, :, 0]
        on_hull[:, i] |= np.all(side > 0.0, axis=1) | np.all(side < 0.0, axis=1)
    sizes = on_hull.sum(axis=1)
    first = np.argsort(~on_hull, axis=1, kind='stable')  # hull vertices first
    vertex = np.where(np.arange(5)[None, :] < sizes[:, None], first, -1)
    others = np.zeros((count, 5, 4), np.int64)
    rows = np.arange(count)
    for i in range(5):
        rest = np.array([k for k in range(5) if k != i])
        rel = pts[:, rest] - pts[:, i, None]
        axis = rel.mean(axis=1, keepdims=True)
        angle = np.arctan2(rel[..., 1] * axis[..., 0] - rel[..., 0] * axis[..., 1],
                           rel[..., 0] * axis[..., 0] + rel[..., 1] * axis[..., 1])
        ordered = rest[np.argsort(angle, axis=1)]  # (g, 4)
        for slot in range(5):
            take = vertex[:, slot] == i
            others[rows[take], slot] = ordered[take]
    return sizes, vertex, others


def _vertex_values(points: np.ndarray, vertex: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Return (g, 5) log cross-ratios of the lines from each hull vertex (NaN past the hull)."""
    g = np.arange(len(points))[:, None]
    safe = np.maximum(vertex, 0)
    origin = points[g, safe]  # (g, 5, 2)
    rel = points[g[:, :, None], others] - origin[:, :, None, :]  # (g, 5, 4, 2)

    def cross(a: int, b: int) -> np.ndarray:
        return rel[..., a, 0] * rel[..., b, 1] - rel[..., a, 1] * rel[..., b, 0]

    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = cross(0, 1) * cross(2, 3) / (cross(0, 2) * cross(1, 3))
        out = np.log(np.abs(ratio))
    out[vertex < 0] = np.nan
    return out


def vertex_keys(points: np.ndarray, sigma_px: float = 0.0) -> tuple:
    """
    Return (hull size (g,), key (g, 5), covariance (g, 5, 5)) of unordered 5-point groups.

    The key needs no point order: at each hull vertex the four lines to the other points,
    taken in angular order, have a cross-ratio (a projective invariant, the same read in
    either direction); the hull vertices' log cross-ratios, sorted, are unchanged by any
    homography that keeps the points in front (it keeps the hull and reverses at most the
    angular orders) and by any relabelling. One lookup per image group then replaces one
    per hull-consistent order (10 for a pentagon). Columns past the hull size are NaN.
    ``covariance`` propagates isotropic pixel noise ``sigma_px`` to the sorted key (first
    order, numerical); zero when sigma_px is 0.
    """
    pts = np.asarray(points, dtype=float)
    sizes, vertex, others = _vertex_layout(pts)
    values = _vertex_values(pts, vertex, others)
    order = np.argsort(np.where(np.isnan(values), np.inf, values), axis=1)
    rows = np.arange(len(pts))[:, None]
    key = values[rows, order]
    cov = np.zeros((len(pts), 5, 5))
    if sigma_px > 0.0 and len(pts):
        scale = np.sqrt(np.mean(np.sum((pts - pts.mean(axis=1, keepdims=True)) ** 2, axis=2),
                                axis=1))
        step = 1e-4 * np.maximum(scale, 1e-12)
        jac = np.zeros((len(pts), 5, 10))
        for c in range(10):
            shift = np.zeros_like(pts)
            shift[:, c // 2, c % 2] = step
            plus = _vertex_values(pts + shift, vertex, others)[rows, order]
            minus = _vertex_values(pts - shift, vertex, others)[rows, order]
            jac[:, :, c] = (plus - minus) / (2.0 * step[:, None])
        jac = np.nan_to_num(jac, nan=0.0, posinf=0.0, neginf=0.0)
        cov = sigma_px ** 2 * np.matmul(jac, jac.transpose(0, 2, 1))
    return sizes, key, cov
