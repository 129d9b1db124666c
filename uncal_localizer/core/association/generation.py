"""
The cold start's five-point hypotheses: homographies, rough poses, rough support.

Steps 1-3 of ``cold_start``'s docstring, for all the hypotheses of a chunk of image groups
at once (``generate_chunk``, from the index's hits: ``lookup``): the least-squares
homography of the five pairs (``_five_point_homographies``), Zhang's focal length from it
and IPPE's rough pose (``plane_pose``), the mount's test under planar motion
(``_fits_mount``), and the rough support that ranks them (``rough_support``: the
detections a rough pose explains, looked up in a grid of bit masks, ``detection_table``),
at every focal length of FOCAL_GRID; a hypothesis whose rough pose misses its own five
detections also enters with its translation re-solved from them (``rough_pose``,
``_resolved_parts``). The square markers' hypotheses (``square_search``) take their
homographies from ``plane_homographies``, and planar motion's pairs (``pair_search``) are
ranked by the same ``rough_support``.

FOCAL_SHARES (the square search's focal lengths too), SCREEN_LANDMARKS and SCREEN_SLACK
(the pair search's screen too) live here; FIRST_FIT_SLACK is ``verification``'s.
"""

from typing import Optional

import numpy as np

from .index import InvariantIndex
from .lookup import ImageKeys, LOOKUP_TAIL, query_hypotheses
from .plane_pose import ippe_poses
from .rough_pose import own_errors, resolved_translations
from .verification import FIRST_FIT_SLACK

# Focal lengths (x image diagonal) tried for the rough pose when Zhang's explains too few.
FOCAL_SHARES = (0.4, 0.6, 0.9, 1.4)
# Focal lengths (x image diagonal) tried on every hypothesis that passes the screen: a
# geometric grid, sqrt(2) apart (within 19 % of any focal length in 0.3..2.3 diagonals;
# the first fit, with square pixels and a centred principal point, corrects the rest).
FOCAL_GRID = tuple(0.35 * 2.0 ** (k / 2.0) for k in range(6))
# Planar motion: how far a rough pose's axes (world z components) and height (share of
# its distance to the group) may stray from the mount's.
PLANAR_AXIS_TOLERANCE = 0.3
PLANAR_HEIGHT_TOLERANCE = 0.45
# The rough support is screened with the group's SCREEN_LANDMARKS nearest landmarks, at
# SCREEN_SLACK detections below the full count's bar (bench rooms: a true hypothesis keeps
# 9-13 of its 11-15 there; 5 % of all hypotheses pass).
SCREEN_LANDMARKS = 20
SCREEN_SLACK = 1
# A hypothesis whose homography pose (Zhang's focal length) puts one of its own five
# landmarks more than RESOLVED_OWN_GATE x the coarse gate from its detection (a thin or
# distant group: 19-2,000 px on the bench rooms) also enters the pool with its translation
# re-solved from the five pairs (``rough_pose``, ``_resolved_parts``), when all five then
# lie within that gate (bench rooms, M = 1,000, seed 19: 0.4-1 % of all hypotheses; the
# true ones of frame 9 at 2.7-4.6 px) and its rough support reaches RESOLVED_MARGIN above
# the bar. Without the own-point gate the re-solved hypotheses flooded the pool (4-6 x
# more promising, twice the verifications) and slowed generation; replacing the
# homography poses instead of adding to them lost a frame found before (frame 1).
RESOLVED_OWN_GATE = 0.25
RESOLVED_MARGIN = 1
FOCAL_SLACK = 3  # hypotheses this many detections short with Zhang's focal try FOCAL_SHARES


def _five_point_homographies(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """
    Return (h, 3, 3) least-squares homographies taking ``source`` (h, 5, 2) to ``target``.

    All five pairs, not four: the exact homography of four noisy pairs leaves the fifth
    unused and, for a small group, amplifies the noise past the coarse gate (bench rooms,
    M = 100: 4 frames in 40 whose only true hypothesis' rough pose, even at the true
    focal length, was 1-3.5 m off and explained 5-6 detections; with all five pairs
    0.03-0.6 m and 11-12). Linear (DLT with H_33 = 1) in coordinates centred on each
    group's source centroid, which lies in front of the camera (so H_33 != 0 there).

    The 10 equations in 8 unknowns are solved by elimination, not as an 8 x 8 system: the
    equations of u are P h1 = u + D_u Q g and those of v P h2 = v + D_v Q g, with
    P = [x y 1] the centred source points, Q = [x y], D_u = diag(u) and g = (h31, h32).
    For a given g, h1 and h2 are P's least-squares solutions, leaving the residuals
    -M (u + D_u Q g) and -M (v + D_v Q g) (M: the projector off P's columns); g is then
    a 2 x 2 least-squares problem. The same minimiser as the normal equations of all 8
    unknowns (to rounding), in closed form on (5, h) arrays: np.linalg.solve on the
    8 x 8 systems was a sixth of a cold start's generation at M = 1,000.
    """
    src, dst = np.asarray(source, dtype=float), np.asarray(target, dtype=float)
    mean = src.mean(axis=1)
    # (5, h) layout: the sums over the five points are then four vector additions.
    x, y = np.ascontiguousarray((src - mean[:, None, :]).transpose(2, 1, 0))
    u, v = np.ascontiguousarray(dst.transpose(2, 1, 0))
    sxx, sxy, syy = (x * x).sum(axis=0), (x * y).sum(axis=0), (y * y).sum(axis=0)
    with np.errstate(invalid='ignore', over='ignore', divide='ignore'):
        det = sxx * syy - sxy * sxy

        def solve(w: np.ndarray) -> tuple:
            # P's least-squares coefficients of w (x, y centred: the mean is apart).
            a, b = (x * w).sum(axis=0), (y * w).sum(axis=0)
            return (syy * a - sxy * b) / det, (sxx * b - sxy * a) / det, w.mean(axis=0)

        def off(w: np.ndarray) -> np.ndarray:
            cx, cy, c1 = solve(w)
            return w - c1 - cx * x - cy * y  # M w

        ux, uy, ru, vx, vy, rv = (off(w) for w in (u * x, u * y, u, v * x, v * y, v))
        n11 = (ux * ux + vx * vx).sum(axis=0)
        n12 = (ux * uy + vx * vy).sum(axis=0)
        n22 = (uy * uy + vy * vy).sum(axis=0)
        r1 = -(ux * ru + vx * rv).sum(axis=0)
        r2 = -(uy * ru + vy * rv).sum(axis=0)
        nd = n11 * n22 - n12 * n12
        g1, g2 = (n22 * r1 - n12 * r2) / nd, (n11 * r2 - n12 * r1) / nd
        h11, h12, h13 = solve(u * (1.0 + g1 * x + g2 * y))
        h21, h22, h23 = solve(v * (1.0 + g1 * x + g2 * y))
        # Undo the centring: H [[1, 0, -mx], [0, 1, -my], [0, 0, 1]].
        mx, my = mean[:, 0], mean[:, 1]
        out = np.stack((h11, h12, h13 - h11 * mx - h12 * my,
                        h21, h22, h23 - h21 * mx - h22 * my,
                        g1, g2, 1.0 - g1 * mx - g2 * my), axis=1)
    return out.reshape(-1, 3, 3)


def _rough_poses(index: InvariantIndex, pixels: np.ndarray, key_rows: np.ndarray,
                 source: np.ndarray, groups: np.ndarray, centre: tuple,
                 diagonal: float, focal: Optional[np.ndarray] = None) -> tuple:
    """
    Return (rotation (h, 3, 3), translation (h, 3), f (h,), valid (h,)) per hypothesis.

    Hypothesis i: detections ``key_rows[source[i]]`` image map group ``groups[i]``.
    ``focal`` (h,) replaces Zhang's focal estimate when given (nan: keep Zhang's).

    Steps 1-2 of ``cold_start``'s docstring for all hypotheses at once: the least-squares
    homography of the five pairs (``_five_point_homographies``), Zhang's
    focal length from it (square pixels, principal point ``centre``), then the pose
    (``plane_pose.ippe_poses``).
    """
    hc, solvable, zhang = _homographies(index, pixels, key_rows, source, groups, centre,
                                        diagonal)
    f = zhang if focal is None else np.where(np.isnan(focal), zhang, focal)
    return _poses(index, groups, hc, solvable, f)


def _homographies(index: InvariantIndex, pixels: np.ndarray, key_rows: np.ndarray,
                  source: np.ndarray, groups: np.ndarray, centre: tuple,
                  diagonal: float) -> tuple:
    """
    Return (H (h, 3, 3), solvable (h,), Zhang's focal (h,)) per hypothesis.

    H maps plane coordinates to centred pixels (scaled to max |entry| 1); it does not
    depend on the focal length, so the rough poses of several focal lengths share it.
    """
    if not len(groups):
        return np.zeros((0, 3, 3)), np.zeros(0, bool), np.zeros(0)
    return plane_homographies(index.group_coords[groups], pixels[key_rows[source]], centre,
                              diagonal)


def plane_homographies(coords: np.ndarray, image: np.ndarray, centre: tuple,
                       diagonal: float) -> tuple:
    """
    Return ``_homographies``' tuple for plane coords (h, 5, 2) imaged at (h, 5, 2).

    The five-point hypotheses' homographies (``_homographies``) and the square markers'
    (``square_search``: four corners and the centre) both come from here, so that their
    rough poses are made alike.
    """
    # Image side in centred pixels / diagonal, map side in plane coordinates: both O(1).
    image = (image - np.asarray(centre)) / diagonal
    hc = _five_point_homographies(coords, image)
    hc[:, :2, :] *= diagonal  # plane coords -> centred pixels
    hc /= np.maximum(np.abs(hc).max(axis=(1, 2)), 1e-300)[:, None, None]
    solvable = np.isfinite(hc).all(axis=(1, 2))
    hc[~solvable] = np.eye(3)
    h1, h2 = hc[:, :, 0], hc[:, :, 1]
    a1 = h1[:, 0] * h2[:, 0] + h1[:, 1] * h2[:, 1]
    a2 = h1[:, 0] ** 2 + h1[:, 1] ** 2 - h2[:, 0] ** 2 - h2[:, 1] ** 2
    b1, b2 = h1[:, 2] * h2[:, 2], h1[:, 2] ** 2 - h2[:, 2] ** 2
    with np.errstate(divide='ignore', invalid='ignore'):
        w = -(a1 * b1 + a2 * b2) / (a1 * a1 + a2 * a2)
        f = np.where(w > 0.0, 1.0 / np.sqrt(np.abs(w)), diagonal)
    f = np.where((f > 0.05 * diagonal) & (f < 20.0 * diagonal), f, diagonal)
    return hc, solvable, f


def _poses(index: InvariantIndex, groups: np.ndarray, hc: np.ndarray, solvable: np.ndarray,
           f: np.ndarray) -> tuple:
    """Return ``_rough_poses``' tuple from the homographies ``hc`` and focal lengths ``f``."""
    if not len(groups):
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool)
    origins = np.stack([p.origin for p in index.planes])[index.group_plane[groups]]
    bases = np.stack([p.basis for p in index.planes])[index.group_plane[groups]]
    return ippe_poses(index.group_coords[groups], hc, solvable, f, origins, bases)


def rough_support(index: InvariantIndex, pixels: np.ndarray, groups: np.ndarray,
                  rough: tuple, centre: tuple, gate: float,
                  landmarks: Optional[int] = None,
                  chunk_cells: int = 2_000_000,
                  table: Optional[np.ndarray] = None) -> np.ndarray:
    """
    Return, per hypothesis, how many detections its rough pose explains within ``gate``.

    Step 3 of ``cold_start``'s docstring, without least squares: the group's NEARBY_LANDMARKS
    (``index.group_nearby``; only the ``landmarks`` nearest when given) projected with
    the rough pose, detections near a projected landmark counted (``detection_table``;
    ``table``: that table, when the caller already built it for these pixels and gate).
    """
    rotation, translation, f, valid = rough
    count = len(groups)
    support = np.zeros(count, dtype=np.int64)
    if not count:
        return support
    if table is None:
        table = detection_table(pixels, gate, centre)
    cell = 0.5 * gate
    rows_n, cols_n, words = table.shape
    nearby = index.group_nearby
    if nearby.shape[0] != len(index.groups):
        nearby = np.broadcast_to(np.arange(len(index.positions)), (len(index.groups),
                                                                   len(index.positions)))
    if landmarks is not None:
        nearby = nearby[:, :landmarks]
    # (m, h) layout: one row per nearby landmark, so that the products and the OR over
    # the landmarks are operations on whole rows (the same counts, 15 % faster than the
    # batched 3 x 3 products on (h, m, 3) at M = 1,000).
    coords32 = [np.ascontiguousarray(index.positions[:, k], dtype=np.float32)
                for k in range(3)]
    masks = np.vstack((table.reshape(-1, words), np.zeros((1, words), np.uint64)))
    outside = rows_n * cols_n
    per = max(1, chunk_cells // max(1, nearby.shape[1]))
    for lo in range(0, count, per):
        sl = slice(lo, min(count, lo + per))
        near = np.ascontiguousarray(nearby[groups[sl]].T)  # (m, h)
        points = [c[near] for c in coords32]
        rot = rotation[sl].astype(np.float32)
        shift = translation[sl].astype(np.float32)
        cam = [points[0] * rot[:, k, 0] + points[1] * rot[:, k, 1] + points[2] * rot[:, k, 2]
               + shift[:, k] for k in range(3)]
        z = cam[2]
        front = z > 1e-6
        # Pixels in cell units: f / cell over the depth, the centre folded into the shift.
        fz = (f[sl] / cell).astype(np.float32) / np.where(front, z, np.float32(1.0))
        cu = np.floor(cam[0] * fz + np.float32(centre[0] / cell))
        cv = np.floor(cam[1] * fz + np.float32(centre[1] / cell))
        inside = front & (cu >= 0) & (cu < cols_n) & (cv >= 0) & (cv < rows_n)
        flat = np.where(inside, cv * cols_n + cu, outside).astype(np.int64)
        hit = np.bitwise_or.reduce(masks[flat], axis=0)  # (h, words)
        support[sl] = np.unpackbits(hit.view(np.uint8), axis=1).sum(axis=1)
    support[~valid] = 0
    return support


def detection_table(pixels: np.ndarray, gate: float, centre: tuple) -> np.ndarray:
    """
    Return (rows, cols, words) uint64 bit masks of the detections near each grid cell.

    Bit d of a cell is set when detection d lies within ``gate`` of the centre of the
    cell, on a grid of ``gate / 2`` pixels over the image the detections span.

    A projected landmark's cell then says in one lookup which detections it may explain
    (to within half a cell diagonal, enough for ranking rough poses).
    """
    cell = 0.5 * gate
    top = np.maximum(pixels.max(axis=0), 2.0 * np.asarray(centre)) + gate
    cols, rows = (int(np.ceil(x / cell)) + 1 for x in top)
    words = (len(pixels) + 63) // 64
    cu = (np.arange(cols) + 0.5) * cell
    cv = (np.arange(rows) + 0.5) * cell
    du = cu[None, :, None] - pixels[None, None, :, 0]
    dv = cv[:, None, None] - pixels[None, None, :, 1]
    near = du * du + dv * dv < gate * gate  # (rows, cols, n)
    table = np.zeros((rows, cols, words), dtype=np.uint64)
    for d in range(len(pixels)):
        word, bit = divmod(d, 64)
        table[:, :, word] |= near[:, :, d].astype(np.uint64) << np.uint64(bit)
    return table


def _fits_mount(rough: tuple, mount: np.ndarray, group_points: np.ndarray) -> np.ndarray:
    """
    Return the hypotheses whose rough pose the mount allows: (h,) bool.

    The world z components of the camera's x and z axes are the mount's whatever the yaw
    (R_bc[2, 0], R_bc[2, 2]); the camera's height is the mount's. The rough pose is rough
    (square pixels, principal point at the centre): the tolerances are wide, and the
    height's grows with the distance to the group (a focal error scales the depth).
    """
    rotation, translation, _, valid = rough
    axes = mount[:3, :3]
    centre = -np.einsum('hji,hj->hi', rotation, translation)
    distance = np.linalg.norm(group_points.mean(axis=1) - centre, axis=1)
    height = np.abs(centre[:, 2] - mount[2, 3])
    return (valid & (np.abs(rotation[:, 0, 2] - axes[2, 0]) < PLANAR_AXIS_TOLERANCE)
            & (np.abs(rotation[:, 2, 2] - axes[2, 2]) < PLANAR_AXIS_TOLERANCE)
            & (height < PLANAR_HEIGHT_TOLERANCE * distance))


def generate_chunk(index: InvariantIndex, pixels: np.ndarray, keys: ImageKeys,
                   pick: np.ndarray, mount, min_inliers: int, centre: tuple,
                   diagonal: float, coarse: float, tails: tuple = (None, LOOKUP_TAIL),
                   table: Optional[np.ndarray] = None) -> tuple:
    """
    Return (hypotheses looked up, promising parts) of the image groups ``pick``.

    ``coarse``: the rough support's gate (localize_anonymous passes RANK_GATE_SHARE of the
    diagonal for 6-DOF, COARSE_GATE_SHARE for planar motion); ``tails``: the shell of key
    distances looked up (``query_hypotheses``); ``table``: the pixels'
    ``detection_table`` at that gate (built when None).

    Lookup, rough pose, the mount's test (planar motion), rough support, and near a
    fronto-parallel view (where Zhang's focal is ill-determined) the hypotheses a few
    detections short re-ranked with fixed focal lengths. Promising: rough support >=
    min_inliers - FIRST_FIT_SLACK. The parts are column tuples (source, group, support,
    focal, rotation, translation) in generation order.
    """
    needed = min_inliers - FIRST_FIT_SLACK
    screen = needed - SCREEN_SLACK
    parts = []
    source, hyp_groups = query_hypotheses(index, keys, pick, tails)
    total = len(hyp_groups)
    if table is None:
        table = detection_table(pixels, coarse, centre)
    hc, solvable, zhang = _homographies(index, pixels, keys.rows, source, hyp_groups,
                                        centre, diagonal)
    rough = _poses(index, hyp_groups, hc, solvable, zhang)
    if mount is not None:
        fits = _fits_mount(rough, mount, index.positions[index.groups[hyp_groups]])
        source, hyp_groups = source[fits], hyp_groups[fits]
        hc, solvable, zhang = hc[fits], solvable[fits], zhang[fits]
        rough = tuple(part[fits] for part in rough)
    # Screen with the group's SCREEN_LANDMARKS nearest landmarks (a true hypothesis'
    # rough pose explains most of its detections among them), then count the
    # survivors' support over all NEARBY_LANDMARKS.
    support = rough_support(index, pixels, hyp_groups, rough, centre, coarse,
                            SCREEN_LANDMARKS, table=table)
    focal = np.full(len(hyp_groups), np.nan)  # nan: Zhang's
    near = np.flatnonzero((support < screen) & (support >= screen - FOCAL_SLACK))
    for share in FOCAL_SHARES:
        if not len(near):
            break
        fixed = np.full(len(near), share * diagonal)
        again = rough_support(index, pixels, hyp_groups[near], _poses(
            index, hyp_groups[near], hc[near], solvable[near], fixed), centre, coarse,
            SCREEN_LANDMARKS, table=table)
        better = again > support[near]
        support[near[better]] = again[better]
        focal[near[better]] = fixed[better]
    passed = np.flatnonzero(support >= screen)
    resolved = _resolved_parts(index, pixels, keys, source, hyp_groups, hc, solvable, zhang,
                               rough, mount, min_inliers, centre, diagonal, coarse, table)
    hc, solvable = hc[passed], solvable[passed]
    rotation, translation, f, valid = _poses(
        index, hyp_groups[passed], hc, solvable,
        np.where(np.isnan(focal[passed]), zhang[passed], focal[passed]))
    support = rough_support(index, pixels, hyp_groups[passed],
                            (rotation, translation, f, valid), centre, coarse, table=table)
    # The homography fixes the view of the group's plane whatever the focal length;
    # the landmarks off that plane move with it. Zhang's estimate from five points
    # is often far off (bench rooms: 0.83 x the diagonal for a true 0.58, the fit
    # then settles 4 m away on the plane's one-parameter family), and the rough
    # support does not single out the right focal length either (chance matches
    # within the coarse gate): each focal length of FOCAL_GRID is a hypothesis of its
    # own, ranked with the others by its rough support.
    candidates = [(support, f, rotation, translation)]
    for share in FOCAL_GRID:
        if not len(passed):
            break
        fixed = np.full(len(passed), share * diagonal)
        other = _poses(index, hyp_groups[passed], hc, solvable, fixed)
        again = rough_support(index, pixels, hyp_groups[passed], other, centre, coarse,
                              table=table)
        if mount is not None:  # a focal length of the grid must fit the mount too
            again[~_fits_mount(other, mount,
                               index.positions[index.groups[hyp_groups[passed]]])] = 0
        candidates.append((again, fixed, other[0], other[1]))
    for support, f, rotation, translation in candidates:
        keep = support >= needed
        parts.append((source[passed[keep]], hyp_groups[passed[keep]], support[keep],
                      f[keep], rotation[keep], translation[keep]))
    return total, parts + resolved


def _resolved_parts(index: InvariantIndex, pixels: np.ndarray, keys: ImageKeys,
                    source: np.ndarray, groups: np.ndarray, hc: np.ndarray,
                    solvable: np.ndarray, zhang: np.ndarray, rough: tuple, mount,
                    min_inliers: int, centre: tuple, diagonal: float, coarse: float,
                    table: np.ndarray) -> list:
    """
    Return ``generate_chunk``'s parts of the hypotheses whose rough pose misses its own pairs.

    Hypotheses (``source``, ``groups``; homographies ``hc``; ``rough``: their poses at
    Zhang's focal length ``zhang``) whose five landmarks that pose puts more than
    RESOLVED_OWN_GATE x the coarse gate from their detections get their translation
    re-solved from the five pairs (``rough_pose``), the rotation kept; those whose
    re-solved pose puts all five within that gate are screened again (Zhang's focal
    length, then FOCAL_SHARES a few detections short), and the survivors ranked at every
    focal length of FOCAL_GRID like the others, with re-solved translations, kept at
    RESOLVED_MARGIN above the bar. In addition to the homography poses, which stay in the
    pool as they were.
    """
    needed = min_inliers - FIRST_FIT_SLACK
    screen = needed - SCREEN_SLACK
    gate = RESOLVED_OWN_GATE * coarse
    image = pixels[keys.rows[source]] - np.asarray(centre)  # (h, 5, 2)
    points = index.positions[index.groups[groups]]  # (h, 5, 3)
    rotation, translation, _, valid = rough
    rows = np.flatnonzero(valid & ~(own_errors(rotation, translation, zhang, points, image)
                                    <= gate))
    focal = zhang[rows]
    solved, own = resolved_translations(rotation[rows], focal, points[rows], image[rows])
    close = own <= gate
    support = np.zeros(len(rows), np.int64)
    support[close] = rough_support(index, pixels, groups[rows[close]], (
        rotation[rows[close]], solved[close], focal[close], np.ones(int(close.sum()), bool)),
        centre, coarse, SCREEN_LANDMARKS, table=table)
    near = np.flatnonzero(close & (support < screen) & (support >= screen - FOCAL_SLACK))
    focal = focal.copy()
    for share in FOCAL_SHARES:
        if not len(near):
            break
        fixed = np.full(len(near), share * diagonal)
        other = _resolved(index, pixels, keys, source[rows[near]], groups[rows[near]],
                          _poses(index, groups[rows[near]], hc[rows[near]],
                                 solvable[rows[near]], fixed), centre, gate)
        again = rough_support(index, pixels, groups[rows[near]], other, centre, coarse,
                              SCREEN_LANDMARKS, table=table)
        better = again >= screen
        support[near[better]] = again[better]
        focal[near[better]] = fixed[better]
        near = near[~better]
    kept = rows[support >= screen]
    focal = focal[support >= screen]
    parts = []
    for f in [focal] + [np.full(len(kept), share * diagonal) for share in FOCAL_GRID]:
        if not len(kept):
            break
        # (No own-point gate here: at another focal length the homography's rotation
        # leaves the five a few pixels further off; frame 3's true hypothesis, 10 px off
        # at 0.99 diagonals, was verified only from there.)
        other = _resolved(index, pixels, keys, source[kept], groups[kept],
                          _poses(index, groups[kept], hc[kept], solvable[kept], f), centre,
                          np.inf)
        again = rough_support(index, pixels, groups[kept], other, centre, coarse,
                              table=table)
        if mount is not None:
            again[~_fits_mount(other, mount, index.positions[index.groups[groups[kept]]])] = 0
        keep = again >= needed + RESOLVED_MARGIN
        parts.append((source[kept[keep]], groups[kept[keep]], again[keep], f[keep],
                      other[0][keep], other[1][keep]))
    return parts


def _resolved(index: InvariantIndex, pixels: np.ndarray, keys: ImageKeys,
              source: np.ndarray, groups: np.ndarray, rough: tuple, centre: tuple,
              gate: float) -> tuple:
    """
    Return ``rough`` with every translation re-solved from the hypothesis' five pairs.

    ``rough``: the (rotation, translation, f, valid) tuple of hypotheses (``source``,
    ``groups``); a row whose re-solved pose puts one of its five landmarks more than
    ``gate`` pixels from its detection (or behind the camera) is invalid.
    """
    rotation, _, f, valid = rough
    solved, own = resolved_translations(
        rotation, f, index.positions[index.groups[groups]],
        pixels[keys.rows[source]] - np.asarray(centre))
    good = valid & (own <= gate)
    return rotation, np.where(good[:, None], solved, 0.0), f, good
