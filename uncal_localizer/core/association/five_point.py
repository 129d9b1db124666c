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

from itertools import permutations
from typing import List, Sequence

import numpy as np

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


def features(values: np.ndarray) -> np.ndarray:
    """Return the (g, 4) lookup features: log|I1|, log|I2| and the signs x SIGN_SEPARATION."""
    values = np.asarray(values, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        logs = np.log(np.abs(values))
    return np.column_stack((logs, SIGN_SEPARATION * np.sign(values)))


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
