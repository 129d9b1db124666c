"""
The cold start's lookup: the image groups' keys, their chi^2 gates and the index's hits.

For each detection and 4 of its ``image_neighbours`` nearest detections, the five-point
invariants in every hull-consistent order (``five_point``) are looked up in the index
(``index``). ``image_keys`` gives each image group its ordering-free key, the key's
covariance (the pixel noise propagated, plus the map's error DEFAULT_RADIUS) and its
lookup radius; ``query_hypotheses`` returns the stored groups within a group's chi^2
gate, or within a shell of key distances (the search passes over the shells inner first:
``cold_start.LOOKUP_STAGES``), each aligned with the image order whose five-point features
are nearest. Each hit is a hypothesis "these 5 detections image these 5 coplanar
landmarks", ranked by ``generation`` and verified by ``verification``.

``chi2_gate`` lives here, where most of its calls are (the lookup asks for 15 gates a
chunk); the verification's chi^2 tests use it too.
"""

from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from .five_point import (all_orders, features, invariants, log_jacobian, neighbour_groups,
                         vertex_keys)
from .index import InvariantIndex, quadratic_coefficients

# Map error on the log-invariants (added to the propagated pixel noise), the chi^2 (2 dof)
# of a key match, and the widest tolerance worth a lookup.
DEFAULT_RADIUS = 0.01
LOOKUP_TAIL = 3e-4  # a true key falls outside its chi^2 gate this rarely (first order)
# The gate is an ellipsoid: an oblique view stretches a key's noise along one direction
# only (bench rooms, M = 100: 5 frames in 40 whose only stored group seen had a radius
# of 2.0-4.7 along it and 42-71 stored keys inside the ellipsoid, as many as a radius
# of 0.3). What a lookup costs is the keys inside the ellipsoid, not its longest axis;
# past MAX_LOOKUP_RADIUS first order no longer holds (a true key fell outside its gate).
MAX_LOOKUP_RADIUS = 5.0
# Keys with a longer axis than this are matched against every stored key of their hull
# size (one matrix product) instead of the KD-tree's ball, which would return most.
BALL_LOOKUP_RADIUS = 1.0
PRODUCT_COLUMNS = 64  # image keys per product with all stored keys (memory: M x 64)


@dataclass(frozen=True)
class ImageKeys:
    """
    The image groups: ordering-free keys (smaller hulls, then best-conditioned, first).

    Group u has hull size ``hulls[u]``, key ``keys[u]`` with covariance ``covariance[u]``
    and lookup radius ``reach[u]``; ``orders[u]`` lists its rows of ``rows`` (the
    hull-consistent orders, -1 padded) whose five-point features ``features`` (covariance
    ``feature_covariance``) align a matched map group with the detections. What
    ``query_hypotheses`` looks up, and what a hypothesis' ordered rows (``rows``) name.
    """

    groups: int
    hulls: np.ndarray  # (u,)
    keys: np.ndarray  # (u, 5)
    covariance: np.ndarray  # (u, 5, 5)
    reach: np.ndarray  # (u,)
    orders: np.ndarray  # (u, 12)
    rows: np.ndarray  # (r, 5) detection indices in one order
    features: np.ndarray  # (r, 4)
    feature_covariance: np.ndarray  # (r, 2, 2)


def _largest_eigenvalue(cov: np.ndarray) -> np.ndarray:
    """Return the largest eigenvalue of each symmetric matrix in (g, k, k)."""
    if not len(cov):
        return np.zeros(0)
    return np.linalg.eigvalsh(cov)[:, -1]


def image_keys(pixels: np.ndarray, image_neighbours: int, radius: float,
               sigma_px: float, ring_neighbours: int = 0) -> ImageKeys:
    """
    Return the image groups' keys with their tolerances (smaller hulls first).

    Tolerance: the pixel noise ``sigma_px`` propagated to each key (``vertex_keys``) and
    each ordered feature (``log_jacobian``), plus ``radius``^2 I for the map's own error.
    Groups whose lookup radius exceeds MAX_LOOKUP_RADIUS (nearly collinear triples: the
    key says little) are dropped. ``ring_neighbours`` > ``image_neighbours``: the groups
    with that many neighbours that are not already in come after the others of their
    hull size (each part well-conditioned first).
    """
    near = neighbour_groups(pixels, image_neighbours)
    ring = []
    if ring_neighbours > image_neighbours:
        ring = sorted(set(neighbour_groups(pixels, ring_neighbours)) - set(near))
    groups = np.asarray(near + ring, dtype=np.int64).reshape(-1, 5)
    outer = np.arange(len(groups)) >= len(near)
    empty = ImageKeys(len(groups), np.zeros(0, np.int64), np.zeros((0, 5)),
                      np.zeros((0, 5, 5)), np.zeros(0), np.zeros((0, 12), np.int64),
                      np.zeros((0, 5), np.int64), np.zeros((0, 4)), np.zeros((0, 2, 2)))
    if not len(groups):
        return empty
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        # Collinear triples (a tag's centre on its diagonals) give non-finite values;
        # those groups and orders are dropped below, or align nothing.
        hulls, keys, cov = vertex_keys(pixels[groups], sigma_px)
    reach = np.full(len(groups), np.inf)
    for hull in np.unique(hulls):
        pick = np.flatnonzero(hulls == hull)
        block = cov[pick][:, :hull, :hull] + radius ** 2 * np.eye(hull)
        cov[np.ix_(pick, np.arange(hull), np.arange(hull))] = block
        with np.errstate(invalid='ignore'):
            reach[pick] = np.sqrt(_lookup_chi2(int(hull)) * _largest_eigenvalue(block))
    finite = np.array([np.isfinite(k[:h]).all() for k, h in zip(keys, hulls)], dtype=bool)
    good = finite & np.isfinite(reach) & (reach <= MAX_LOOKUP_RADIUS)
    keep = np.flatnonzero(good)[np.lexsort((reach[good], outer[good], hulls[good]))]
    if not len(keep):
        return empty
    _, rows, owner = all_orders(pixels, groups[keep])
    with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
        feats = features(invariants(pixels[rows]))
        jac = log_jacobian(pixels[rows])
        fcov = sigma_px ** 2 * np.matmul(jac, jac.transpose(0, 2, 1)) + \
            radius ** 2 * np.eye(2)
    orders = np.full((len(keep), 12), -1, dtype=np.int64)
    slot = np.zeros(len(keep), dtype=np.int64)
    for r, u in enumerate(owner):
        orders[u, slot[u]] = r
        slot[u] += 1
    return ImageKeys(len(groups), hulls[keep], keys[keep], cov[keep], reach[keep], orders,
                     rows, feats, fcov)


def _positive_definite(matrix: np.ndarray) -> bool:
    """Say whether a symmetric matrix is positive definite (Cholesky succeeds)."""
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        return False
    return bool(np.isfinite(matrix).all())


def _inverse_2x2(cov: np.ndarray) -> np.ndarray:
    """
    Return the inverses of (o, 2, 2) covariances; NaN where one is singular or not finite.

    A real tag's centre lies on its diagonals: an order of its five points with a collinear
    triple has an infinite log-invariant Jacobian, so its feature covariance has no inverse;
    its NaN distances then align nothing (a LinAlgError here had ended the frame's search).
    """
    a, b, c, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1]
    with np.errstate(invalid='ignore', over='ignore'):
        det = a * d - b * c
        good = np.isfinite(det) & (det > 0.0) & np.isfinite(cov).all(axis=(1, 2))
        scale = np.where(good, 1.0 / np.where(good, det, 1.0), np.nan)
    out = np.empty_like(cov)
    out[:, 0, 0], out[:, 0, 1] = d * scale, -b * scale
    out[:, 1, 0], out[:, 1, 1] = -c * scale, a * scale
    return out


def _lookup_chi2(dof: int) -> float:
    """Return the chi^2 gate of a key match with ``dof`` components (LOOKUP_TAIL)."""
    return chi2_gate(LOOKUP_TAIL, dof)


def chi2_gate(tail: float, dof: int) -> float:
    """
    Return the chi^2(``dof``) quantile with upper tail ``tail``: ``chi2.isf``'s value.

    ``chdtri`` is the function ``chi2.isf`` evaluates, without its argument checks
    (~0.3 ms a call: the lookup asked for 15 gates per chunk, 5-8 % of its time).
    """
    return float(chdtri(dof, tail))


def query_hypotheses(index: InvariantIndex, keys: ImageKeys, pick: np.ndarray,
                     tails: tuple = (None, LOOKUP_TAIL)) -> tuple:
    """
    Return the hypotheses of the image groups ``pick``: (ordered row (h,), map group (h,)).

    A stored group matches when its vertex key is within the group's chi^2 gate
    (Mahalanobis; ``tails`` (lower, upper): the upper chi^2 tails of the shell of key
    distances kept, lower None from 0); its stored order is then aligned with the image
    order whose five-point features are nearest (the LOOKUP_TAIL gate, 2 dof, and the
    same signs). Per image group, smallest key distance first; the groups in the order
    of ``pick``.

    A key with a short gate takes the stored keys in the ball around it (KD-tree); the
    others' distances to all stored keys of their hull size are one matrix product
    (``index.key_terms``; at M = 1,000 a third of the image groups are seen so obliquely
    that the ball around their gate holds most stored keys, and checking those one group
    at a time was most of the lookup). The hits are then checked exactly.
    """
    lower_tail, upper_tail = tails
    gates = np.array([0.0] + [chi2_gate(upper_tail, k) for k in range(1, 6)])
    floors = np.zeros(6) if lower_tail is None else np.array(
        [0.0] + [chi2_gate(lower_tail, k) for k in range(1, 6)])
    # keys.reach is the LOOKUP_TAIL gate's; a narrower gate has a shorter longest axis.
    shrink = np.sqrt(gates / np.array([1.0] + [_lookup_chi2(k) for k in range(1, 6)]))
    align_gate = _lookup_chi2(2)
    inverse = _inverse_2x2(keys.feature_covariance)
    found_hits, found_keys, found_distance = [], [], []
    for hull in np.unique(keys.hulls[pick]):
        hull = int(hull)
        if hull not in index.trees:
            continue
        chosen = pick[keys.hulls[pick] == hull]
        covariance = keys.covariance[chosen, :hull, :hull]
        usable = np.array([_positive_definite(c) for c in covariance], dtype=bool)
        chosen, covariance = chosen[usable], covariance[usable]
        if not len(chosen):
            continue
        weight = np.linalg.inv(covariance)
        centres = keys.keys[chosen, :hull]
        tree, members = index.trees[hull]
        # Keys whose gate is short: the stored keys in the ball around it (the KD-tree).
        reach = keys.reach[chosen] * shrink[hull]
        narrow = np.flatnonzero(reach <= BALL_LOOKUP_RADIUS)
        balls = tree.query_ball_point(centres[narrow], r=reach[narrow]) if len(narrow) else []
        found = [(np.asarray(ball, dtype=np.int64), np.full(len(ball), c, dtype=np.int64))
                 for c, ball in zip(narrow.tolist(), balls)]
        # The others against all stored keys of this hull size in one product (an oblique
        # view's gate is long along one direction: the ball around it holds most).
        wide = np.flatnonzero(reach > BALL_LOOKUP_RADIUS)
        coefficients = quadratic_coefficients(weight[wide], centres[wide])
        for lo in range(0, len(wide), PRODUCT_COLUMNS):
            distance = index.key_terms[hull] @ coefficients[lo:lo + PRODUCT_COLUMNS].T
            stored, column = np.nonzero((distance < gates[hull] + 1e-6)
                                        & (distance >= floors[hull] - 1e-6))
            found.append((stored, wide[lo + column]))
        if not found:
            continue
        stored = np.concatenate([f[0] for f in found])
        column = np.concatenate([f[1] for f in found])
        delta = index.group_keys[members[stored], :hull] - centres[column]
        exact = np.einsum('hi,hij,hj->h', delta, weight[column], delta)
        inside = (exact < gates[hull]) & (exact >= floors[hull])
        stored, column, exact = stored[inside], column[inside], exact[inside]
        found_hits.append(members[stored])
        found_keys.append(chosen[column])
        found_distance.append(exact)
    if not found_hits:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    hits = np.concatenate(found_hits)
    owner = np.concatenate(found_keys)
    key_distance = np.concatenate(found_distance)
    # Align: per hit, the image order of its group whose (I1, I2) is nearest the stored
    # group's, with the same signs (all hits at once; the orders -1 padded, never chosen).
    rows = keys.orders[owner]  # (h, 12)
    padded = rows < 0
    rows = np.where(padded, 0, rows)
    stored = index.group_features[hits]  # (h, 4)
    image = keys.features[rows]  # (h, 12, 4)
    inv = inverse[rows]  # (h, 12, 2, 2)
    d0 = stored[:, None, 0] - image[..., 0]
    d1 = stored[:, None, 1] - image[..., 1]
    with np.errstate(invalid='ignore', over='ignore'):
        distance = (d0 * (inv[..., 0, 0] * d0 + inv[..., 0, 1] * d1)
                    + d1 * (inv[..., 1, 0] * d0 + inv[..., 1, 1] * d1))
    same_signs = (stored[:, None, 2] == image[..., 2]) & (stored[:, None, 3] == image[..., 3])
    distance = np.where(same_signs & ~padded & np.isfinite(distance), distance, np.inf)
    best = np.argmin(distance, axis=1)
    keep = np.flatnonzero(distance[np.arange(len(best)), best] < align_gate)
    # (A geometric-hashing vote over the pairs ranked the true hypotheses lower on the
    # bench rooms: it is not used.)
    # Image groups in the order of ``pick``, each one's hits by key distance (stable).
    position = np.empty(int(pick.max(initial=-1)) + 1, dtype=np.int64)
    position[pick] = np.arange(len(pick))
    keep = keep[np.lexsort((key_distance[keep], position[owner[keep]]))]
    return rows[keep, best[keep]], hits[keep]
