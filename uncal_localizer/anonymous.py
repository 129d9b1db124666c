"""
The pipeline's side of anonymous landmarks (issue 19): which map landmark each detection is.

ROS-free. :class:`AnonymousAssociator` turns a frame's anonymous pixels into map ids, by
prediction while a pose is known (``core.association.predicted``: the tracker's predicted
pixels and joint covariance, gated assignment, joint compatibility, ambiguous detections
left out) and by the invariants index otherwise (``core.association.cold_start``; an
ambiguous answer gives no pose). :class:`Association` is what a user can inspect: per
anonymous detection (in the message's order) the map id it was matched to, or -1.
"""

from dataclasses import dataclass, replace
import math
import time
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import chdtri

from .core.association.cold_start import (localize_anonymous, MAX_CLUTTER_SHARE,
                                          verify_from_pose)
from .core.association.index import build_index, InvariantIndex, map_digest
from .core.association.lens_memory import LensMemory
from .core.association.predicted import (AMBIGUITY_MARGIN, associate,
                                         DEFAULT_GATE_PROBABILITY, PixelCovariance, Predictor)
from .core.association.squares import image_squares, map_squares, ORDERS
from .core.candidate import Candidate, Intrinsics
from .core.errors import LocalizationError
from .core.pose import solve_pose
from .maps.landmark_map import LandmarkMap

METHOD_NONE = 'none'
METHOD_PREDICTION = 'prediction'
METHOD_INDEX = 'index'
# Fewest landmarks a cold start from the index must explain: fewer let a wrong
# association fit with free internals (bench rooms, see core.association.verification).
MIN_INDEX_INLIERS = 9
# Zoom-step search: agreement radius, and the variance (px^2) the 2 % factor grid and the
# principal point's drift add to a scaled prediction.
ZOOM_GATE_PX = 8.0
FRAME_MODE_SPREAD = 0.1  # frame mode: independent share of the motion variance
ZOOM_VARIANCE = 16.0
# An anchoring square marker is trusted while this many standard deviations of its widest
# predicted pixel stay short of the nearest other marker in view (``_spaced``).
ANCHOR_SPACING = 2.0


class StaleIndexError(ValueError):
    """The invariants index was built from another map (ids or positions changed)."""


@dataclass
class Association:
    """
    Per anonymous detection the map id it was matched to, or -1 (clutter, unmatched, left out).

    ``method``: prediction (a pose was known), index (cold start) or none; ``status``:
    associated, or the cold start's localized / ambiguous / not_found, or why nothing was
    tried (no_index, no_image_size, identified); ``ambiguous``: detections left out because
    two landmarks could explain them; ``seconds``: time spent associating.
    """

    landmark_ids: np.ndarray
    method: str = METHOD_NONE
    status: str = 'none'
    ambiguous: int = 0
    seconds: float = 0.0

    @property
    def associated(self) -> int:
        """Return how many anonymous detections were matched to a landmark."""
        return int(np.count_nonzero(self.landmark_ids >= 0))

    def describe(self) -> str:
        """Return 'detection:id' pairs of the matched detections, e.g. '0:12 3:7'."""
        matched = np.flatnonzero(self.landmark_ids >= 0)
        return ' '.join(f'{i}:{self.landmark_ids[i]}' for i in matched)


ASSOCIATION_TOPIC = '/association'
# The simulator's truth of it (simulate.py), which replay checks the association against.
ASSOCIATION_TRUTH_TOPIC = '/ground_truth/association'


def association_values(association: Association, stamp_ns: int) -> list:
    """
    Return the (key, value) strings of an association, as diagnostic KeyValues.

    ``landmark_ids`` lists, per anonymous detection in the message's order, the map id it
    was matched to or -1. The node publishes these on ``association`` and replay writes
    them to the output bag (diagnostic_msgs/DiagnosticArray, one status a frame).
    """
    return [('stamp_ns', str(int(stamp_ns))), ('method', association.method),
            ('status', association.status),
            ('anonymous_detections', str(len(association.landmark_ids))),
            ('associated', str(association.associated)),
            ('ambiguous', str(association.ambiguous)),
            ('landmark_ids', ' '.join(str(int(i)) for i in association.landmark_ids)),
            ('association_ms', f'{1e3 * association.seconds:.3f}')]


def anonymous_index(landmark_map: LandmarkMap,
                    index: Optional[InvariantIndex] = None) -> Optional[InvariantIndex]:
    """
    Return the index to use for ``landmark_map``: ``index`` checked, or one built now.

    Raise StaleIndexError when ``index`` was built from other landmarks than the map's
    anonymous ones. None when the map has no anonymous landmarks.
    """
    if not landmark_map.has_anonymous:
        return None
    rows = np.flatnonzero(np.isin(landmark_map.ids, landmark_map.anonymous_ids))
    ids, positions = landmark_map.ids[rows], landmark_map.positions[rows]
    if index is None:
        return build_index(ids, positions)
    if index.map_digest != map_digest(ids, positions):
        raise StaleIndexError(
            'the invariants index was built from another map (landmark ids or positions of '
            'the anonymous landmarks changed): rebuild it with uncal_localizer_index')
    return index


class AnonymousAssociator:
    """Associate a frame's anonymous detections with the map's anonymous landmarks."""

    def __init__(self, landmark_map: LandmarkMap, index: Optional[InvariantIndex]) -> None:
        """Keep the anonymous landmarks of ``landmark_map`` and the (checked) ``index``."""
        rows = np.flatnonzero(np.isin(landmark_map.ids, landmark_map.anonymous_ids))
        self.ids = landmark_map.ids[rows]
        self.positions = landmark_map.positions[rows]
        self.index = index
        self._predictor = Predictor(self.positions)
        self._squares = map_squares(self.positions)

    def _anchored(self, predicted: np.ndarray, rows: np.ndarray, joint: PixelCovariance,
                  pixels: np.ndarray, variances: np.ndarray, answer):
        """
        Return the association anchored on one square marker, or ``answer`` without one.

        When the prediction spreads wider than a marker's corners (every corner ambiguous)
        but less than the markers' spacing, a whole image square (``squares``) matches one
        predicted map square: the five pairs' joint innovation against every visible map
        square in its eight orders; the best, inside the chi^2(10) gate and clear of every
        other by AMBIGUITY_MARGIN, conditions the prediction (``associate(known=...)``)
        for the other detections.
        """
        image = image_squares(pixels)
        at = np.full(len(self.ids), -1, dtype=np.int64)
        at[rows] = np.arange(len(rows))
        visible = self._squares.rows[np.all(at[self._squares.rows] >= 0, axis=1)]
        if not len(image) or not len(visible):
            return answer
        landmarks = at[visible][:, ORDERS].reshape(-1, 5)  # (s * 8, 5)
        pairs_l = np.repeat(landmarks, len(image), axis=0)
        pairs_d = np.tile(image, (len(landmarks), 1))
        width = joint.factor.shape[1]
        factor = joint.factor.reshape(-1, 2, width)[pairs_l].reshape(len(pairs_l), 10, width)
        noise = (joint.diagonal.reshape(-1, 2)[pairs_l]
                 + variances[pairs_d][:, :, None]).reshape(len(pairs_l), 10)
        s = np.matmul(factor, factor.transpose(0, 2, 1))
        s[:, np.arange(10), np.arange(10)] += noise
        r = (pixels[pairs_d] - predicted[pairs_l]).reshape(len(pairs_l), 10)
        try:
            d2 = np.einsum('ci,ci->c', r, np.linalg.solve(s, r[:, :, None])[:, :, 0])
        except np.linalg.LinAlgError:
            return answer
        d2[~np.isfinite(d2)] = np.inf
        best = int(np.argmin(d2))
        share = np.isin(pairs_d, pairs_d[best]).any(axis=1) | \
            np.isin(pairs_l, pairs_l[best]).any(axis=1)
        share[best] = False
        rival = d2[share].min(initial=np.inf)
        if not d2[best] < chdtri(10, 1.0 - DEFAULT_GATE_PROBABILITY) or \
                rival - d2[best] <= AMBIGUITY_MARGIN:
            return answer
        anchor_l, anchor_d = pairs_l[best], pairs_d[best]
        if not self._spaced(predicted, joint, at, visible, anchor_l):
            return answer
        rest = np.setdiff1d(np.arange(len(pixels)), anchor_d)
        found = associate(predicted, joint, pixels[rest], variances[rest],
                          known=(anchor_l, pixels[anchor_d], variances[anchor_d]))
        landmark = np.full(len(pixels), -1, dtype=np.int64)
        landmark[rest] = found.landmark
        landmark[anchor_d] = anchor_l
        ambiguous = np.zeros(len(pixels), bool)
        ambiguous[rest] = found.ambiguous
        return replace(found, landmark=landmark, ambiguous=ambiguous)

    def _spaced(self, predicted: np.ndarray, joint: PixelCovariance, at: np.ndarray,
                visible: np.ndarray, anchor: np.ndarray) -> bool:
        """
        Say whether the prediction spreads less than the markers' spacing about ``anchor``.

        The joint test ranks only the squares predicted in view, so a prediction spread as
        wide as the spacing of the markers can hold the true square out of view and rank a
        neighbour best (the real darien_stairs tags, every 4th frame: a new track's
        predicted pixels spread 600-900 px, and a tag one step away anchored a pose
        0.25 m off). The anchor counts only when ANCHOR_SPACING standard deviations of its
        widest predicted pixel fall short of the nearest other visible square's centre.
        """
        var_u, var_v, cov_uv = joint.blocks()
        half = 0.5 * (var_u[anchor] + var_v[anchor])
        spread = float(np.sqrt(np.max(half + np.sqrt(
            (0.5 * (var_u[anchor] - var_v[anchor])) ** 2 + cov_uv[anchor] ** 2))))
        centres = predicted[at[visible[:, 4]]]
        own = predicted[anchor[4]]
        others = np.linalg.norm(centres - own, axis=1)
        others = others[others > 0.0]
        return bool(len(others)) and ANCHOR_SPACING * spread < float(others.min())

    def by_prediction(self, rotation: np.ndarray, camera_position: np.ndarray, model,
                      params: np.ndarray, covariance: np.ndarray, pixels: np.ndarray,
                      variances: np.ndarray, image_size: Optional[tuple] = None,
                      extra_variance: float = 0.0, needed: int = 0,
                      principal_point: Optional[tuple] = None,
                      known: Optional[tuple] = None) -> Association:
        """
        Match ``pixels`` to the landmarks predicted in front of the camera (and in view).

        ``covariance`` is over (c, phi, free internals of ``model``); ``extra_variance``
        px^2 is added to the predictions as a shift common to all of them plus
        FRAME_MODE_SPREAD of it apart (frame mode: motion since the last pose). When
        fewer than ``needed`` detections are associated and ``principal_point`` is given,
        a zoom step is looked for (``zoom_scale``): the predictions scaled about the
        principal point by the factor most detections agree with, then associated again.
        ``known`` ((q, 3) map points, (q, 2) pixels, (q,) variances): the frame's identified
        detections, which condition the prediction (``predicted.associate``).
        """
        started = time.perf_counter()
        none = np.full(len(pixels), -1, dtype=np.int64)
        if not len(self.ids) or not len(pixels):
            return Association(none, METHOD_PREDICTION, 'associated', 0,
                               time.perf_counter() - started)

        def visible(pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
            if image_size is None:
                return (depth > 0.0) & np.isfinite(pixels).all(axis=1)
            # The bounds exclude what is not finite as well (NaN and inf fail them).
            width, height = image_size
            slack = 0.1 * max(width, height)
            u, v = pixels[:, 0], pixels[:, 1]
            return ((depth > 0.0) & (u > -slack) & (u < width + slack)
                    & (v > -slack) & (v < height + slack))

        with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            predicted, joint, _, rows = self._predictor(rotation, camera_position, model,
                                                        params, covariance, visible)
            given = None
            if known is not None and len(known[0]) and len(rows):
                # The identified landmarks' predictions share the state (the same root):
                # their factor rows stack under the anonymous ones'.
                seen, spread, _, front = Predictor(known[0])(rotation, camera_position,
                                                             model, params, covariance,
                                                             visible)
                if len(front):
                    both = PixelCovariance(np.vstack((joint.factor, spread.factor)),
                                           np.concatenate((joint.diagonal, spread.diagonal)))
                    given = (both, np.vstack((predicted[rows], seen[front])), front)
        if given is not None:
            both, stacked, front = given
            if extra_variance > 0.0:
                both = both.with_common_shift(extra_variance, FRAME_MODE_SPREAD)
            answer = associate(stacked, both, pixels, variances,
                               known=(len(rows) + np.arange(len(front)), known[1][front],
                                      np.asarray(known[2], dtype=float)[front]))
            joint = both.subset(np.arange(len(rows)))
        else:
            if extra_variance > 0.0:
                # Motion since the pose moves the whole image mostly together: a shift
                # common to every landmark (correlated, which the joint test sees) plus a
                # tenth apart.
                joint = joint.with_common_shift(extra_variance, FRAME_MODE_SPREAD)
            answer = associate(predicted[rows], joint, pixels, variances)
            if answer.ambiguous.sum() > answer.count and len(self._squares.rows):
                answer = self._anchored(predicted[rows], rows, joint, pixels, variances,
                                        answer)
        status = 'associated'
        if answer.count < needed and principal_point is not None and len(rows) >= needed:
            centre = np.asarray(principal_point, dtype=float)
            scale = zoom_scale(predicted[rows], pixels, centre, needed)
            if scale is not None:
                zoomed = centre + scale * (predicted[rows] - centre)
                again = associate(zoomed, joint.scaled(scale, ZOOM_VARIANCE), pixels,
                                  variances)
                if again.count > answer.count:
                    answer, status = again, f'associated after a zoom step x{scale:.2f}'
        ids = np.where(answer.landmark >= 0, self.ids[rows[np.maximum(answer.landmark, 0)]],
                       -1).astype(np.int64) if len(rows) else none
        return Association(ids, METHOD_PREDICTION, status,
                           int(np.count_nonzero(answer.ambiguous)),
                           time.perf_counter() - started)

    def by_index(self, pixels: np.ndarray, image_size: Optional[tuple], *, sigma_px: float,
                 inlier_threshold_px: float, min_inliers: int, time_budget_s: float,
                 rng: np.random.Generator, motion: str = 'free',
                 camera_in_base: Optional[np.ndarray] = None,
                 max_clutter_share: float = MAX_CLUTTER_SHARE,
                 lens: Optional[LensMemory] = None, confirm: bool = False) -> tuple:
        """
        Return (Association, ColdStartResult or None) of a cold start from the index.

        ``motion='planar'`` with the mount ``camera_in_base`` searches with the four
        unknowns of a ground robot (core.association.cold_start.localize_anonymous).
        ``lens``: a fisheye lens an earlier track estimated; the search then runs on the
        pixels undistorted through it (``lens_memory``), the association is the raw
        pixels' all the same (the cold start's pose is the undistorted image's).
        ``confirm`` (without a lens): a localized answer whose association fits a fisheye
        (``solve_pose`` distortion auto) is searched again through that lens.
        """
        started = time.perf_counter()
        none = np.full(len(pixels), -1, dtype=np.int64)
        if self.index is None:
            return Association(none, METHOD_INDEX, 'no_index'), None
        if image_size is None:
            return Association(none, METHOD_INDEX, 'no_image_size'), None
        search = {'sigma_px': sigma_px, 'inlier_threshold_px': inlier_threshold_px,
                  'min_inliers': max(min_inliers, MIN_INDEX_INLIERS),
                  'time_budget_s': time_budget_s, 'rng': rng, 'motion': motion,
                  'camera_in_base': camera_in_base, 'max_clutter_share': max_clutter_share}
        through = lens if lens is not None and lens.intrinsics is not None else None
        association, result = self._search(pixels, image_size, through, search)
        if through is None and confirm and result.status == 'localized':
            association, result = self._confirmed(pixels, image_size, association, result,
                                                  search, rng)
        if result.status == 'localized' and not self._roles_kept(pixels, association):
            association = np.full(len(pixels), -1, dtype=np.int64)
            result = replace(result, status='not_found', pose=None,
                             association=np.full(len(result.association), -1, np.int64))
        return Association(association, METHOD_INDEX, result.status, 0,
                           time.perf_counter() - started), result

    def _roles_kept(self, pixels: np.ndarray, association: np.ndarray) -> bool:
        """
        Say whether no square marker's centre and corner trade places in ``association``.

        A detection that is only ever an image square's centre (``squares.image_squares``:
        on both diagonals of four others, which a tag's centre is through any lens) images
        a map square's centre, a corner a corner. Raw darien_stairs, every id hidden: the
        free internals absorbed a small tag's centre taken for its corner and a corner for
        its centre, through the remembered lens (frame mode, frame 283: 0.145 m off) and
        before any (a pinhole answer, frame 135 of a replay started at 135: 4 of 19
        wrong, 0.34 m off, NEES 359). Such an answer is not one a pose stands behind.
        """
        image = _disjoint(pixels, image_squares(pixels))
        if not len(image) or not len(self._squares.rows):
            return True
        centre = np.zeros(len(pixels), bool)
        corner = np.zeros(len(pixels), bool)
        centre[image[:, 4]] = True
        corner[image[:, :4].ravel()] = True
        is_centre = np.zeros(len(self.ids), bool)
        is_corner = np.zeros(len(self.ids), bool)
        is_centre[self._squares.rows[:, 4]] = True
        is_corner[self._squares.rows[:, :4].ravel()] = True
        matched = np.flatnonzero(association >= 0)
        rows = self._nearest_rows(association[matched])
        detection_centre = centre[matched] & ~corner[matched]
        detection_corner = corner[matched] & ~centre[matched]
        landmark_centre = is_centre[rows] & ~is_corner[rows]
        landmark_corner = is_corner[rows] & ~is_centre[rows]
        return not np.any((detection_centre & landmark_corner)
                          | (detection_corner & landmark_centre))

    def _search(self, pixels: np.ndarray, image_size: tuple, lens: Optional[LensMemory],
                search: dict, held: bool = True) -> tuple:
        """
        Return (association (n,), ColdStartResult) of the index, through ``lens``.

        ``held``: the answer through a lens must also be the lens's (``_lens_explains``),
        else it is not_found. ``_confirmed`` searches without: its lens is fitted to the
        very answer it checks (a pinhole answer's few tags, fx 308 / fy 320 where the
        track's lens has 287), and its own rule decides between the two answers.
        """
        seen, usable = (pixels, None) if lens is None else lens.undistort(pixels)
        if usable is not None:
            seen = seen[usable]
        result = localize_anonymous(self.index, seen, image_size, **search)
        association = result.association.copy()
        if usable is not None:
            association = np.full(len(pixels), -1, dtype=np.int64)
            association[usable] = result.association
            if held and result.status == 'localized':
                kept = self._lens_explains(lens, pixels, association, result, len(seen),
                                           search)
                if kept is None:
                    none = np.full(len(pixels), -1, dtype=np.int64)
                    return none, replace(result, status='not_found', pose=None,
                                         association=np.full(len(seen), -1, dtype=np.int64))
                association = np.where(kept, association, -1)
                result = replace(result, association=association[usable])
        return association, result

    def _nearest_rows(self, ids: np.ndarray) -> np.ndarray:
        """Return the rows of ``ids`` among the anonymous landmarks (sorted search, clipped)."""
        order = np.argsort(self.ids)
        return order[np.minimum(np.searchsorted(self.ids[order], ids), len(order) - 1)]

    def _rows(self, ids: np.ndarray) -> Optional[np.ndarray]:
        """Return the rows of ``ids`` among the anonymous landmarks, or None if one is not."""
        rows = self._nearest_rows(ids)
        return rows if np.all(self.ids[rows] == ids) else None

    def _lens_explains(self, lens: LensMemory, pixels: np.ndarray, association: np.ndarray,
                       result, searched: int, search: dict) -> Optional[np.ndarray]:
        """
        Return (n,) bool: the matches of a localized answer the lens explains, or None.

        The search fits free pinhole internals to the undistorted pixels; they are the
        lens's only when the association is right: the lens held (``LensMemory.explained``,
        the pose refitted from the search's) must explain as many matches within the
        inlier threshold as the search needs of the ``searched`` detections (min_inliers
        and the clutter rule), else None; the matches it does not explain are left out.
        Raw darien_stairs, every id hidden, frame mode: a staircase shifted by a tag (16 of
        18 wrong, fitted fx 546 against the lens's 287, published 1.9 m off) had 1 match
        within; a tag's corners swapped (fitted fx 475, 0.95 m off) left the 2 out.
        """
        matched = np.flatnonzero(association >= 0)
        rows = self._rows(association[matched])
        if rows is None or result.pose is None:
            return None
        bar = max(search['min_inliers'],
                  math.ceil((1.0 - search['max_clutter_share']) * searched - 1e-9))
        explained = lens.explained(self.positions[rows], pixels[matched],
                                   result.pose.as_candidate(), search['inlier_threshold_px'],
                                   search['sigma_px'])
        if int(np.count_nonzero(explained)) < bar:
            return None
        kept = np.zeros(len(pixels), bool)
        kept[matched[explained]] = True
        return kept

    def _confirmed(self, pixels: np.ndarray, image_size: tuple, association: np.ndarray,
                   result, search: dict, rng: np.random.Generator) -> tuple:
        """
        Return (association, ColdStartResult) of a pinhole search checked for a lens.

        The index and the square search hold for pinhole images: through an unknown
        fisheye (raw darien_stairs, every id hidden) the free pinhole fit absorbed the
        lens over a few tags and took whole tags for the tag one step away (0.26-1.7 m
        off), where the twin test that refuses a shifted staircase compares poses that
        each explain another part of the image. When the association's own fit says the
        lens distorts (``solve_pose`` distortion auto), the equidistant lens it fits
        (``fisheye2``) undistorts the pixels and the index is searched again. The answer
        that explains more detections is kept; two that explain as many and name another
        landmark for a detection, or a lens that gives no answer, leave the frame
        ambiguous (no pose). On the undistorted stairs (a pinhole-like lens fitted) the
        two agree; on the raw ones the lens's answer explained 13-17 of 15-20 detections
        where the pinhole one took 12-13 wrong, or named 1 of 12 otherwise.
        """
        matched = np.flatnonzero(association >= 0)
        rows = self._rows(association[matched])
        if not len(matched) or rows is None:
            return association, result
        points, seen = self.positions[rows], pixels[matched]
        fit = {'model': 'free', 'image_size': image_size,
               'inlier_threshold_px': search['inlier_threshold_px'], 'rng': rng}
        try:
            if solve_pose(points, seen, distortion='auto', **fit).distortion is None:
                return association, result
        except LocalizationError:
            return association, result
        lens = LensMemory()
        try:
            lens.remember(solve_pose(points, seen, distortion='fisheye2', **fit).intrinsics)
        except LocalizationError:
            pass
        if lens.intrinsics is not None:
            again, answer = self._search(pixels, image_size, lens, search, held=False)
            if answer.status == 'localized':
                explained = np.count_nonzero(again >= 0)
                both = (again >= 0) & (association >= 0)
                if explained > len(matched):
                    return again, answer
                if np.all(again[both] == association[both]):
                    return association, result
        none = np.full(len(pixels), -1, dtype=np.int64)
        return none, replace(result, status='ambiguous', pose=None, association=none)

    def by_pose(self, start: Candidate, pixels: np.ndarray, image_size: Optional[tuple], *,
                sigma_px: float, inlier_threshold_px: float, min_inliers: int,
                rng: np.random.Generator, motion: str = 'free',
                camera_in_base: Optional[np.ndarray] = None,
                max_clutter_share: float = MAX_CLUTTER_SHARE) -> Optional[Association]:
        """
        Return the association a known camera ``start`` proposes, verified as a cold start's.

        Frame mode (no tracker): the last pose proposes, ``verify_from_pose`` checks (the
        cold start's tests and its twin refusal, at least ``min_inliers`` and
        MIN_INDEX_INLIERS explained). Its internals are taken as a pinhole's (the
        verification fits the pixels as given). None without an index or image size.
        """
        if self.index is None or image_size is None:
            return None
        started = time.perf_counter()
        k = start.intrinsics
        pinhole = Candidate(start.rotation, start.translation,
                            Intrinsics(k.fx, k.fy, k.u0, k.v0))
        result = verify_from_pose(self.index, pixels, image_size, pinhole, sigma_px=sigma_px,
                                  inlier_threshold_px=inlier_threshold_px,
                                  min_inliers=max(min_inliers, MIN_INDEX_INLIERS), rng=rng,
                                  motion=motion, camera_in_base=camera_in_base,
                                  max_clutter_share=max_clutter_share)
        status = 'associated' if result.status == 'localized' else result.status
        return Association(result.association.copy(), METHOD_PREDICTION, status, 0,
                           time.perf_counter() - started)


def _disjoint(pixels: np.ndarray, squares: np.ndarray) -> np.ndarray:
    """
    Return the image squares that share no detection, tightest first.

    ``image_squares`` also finds squares across markers (a corner of one tag on the
    diagonals of four corners of its neighbours: raw darien_stairs frame 283 held 2 such
    among 3 tags); a marker's own square is the tightest about its centre.
    """
    if not len(squares):
        return squares
    spread = np.linalg.norm(pixels[squares[:, :4]] - pixels[squares[:, 4:5]], axis=2).sum(axis=1)
    used = np.zeros(len(pixels), bool)
    kept = []
    for row in squares[np.argsort(spread, kind='stable')]:
        if not used[row].any():
            used[row] = True
            kept.append(row)
    return np.array(kept, np.int64).reshape(-1, 5)


def zoom_scale(predicted: np.ndarray, pixels: np.ndarray, centre: np.ndarray,
               needed: int) -> Optional[float]:
    """
    Return the zoom factor about ``centre`` that brings most predictions onto detections.

    Factors 0.5..2 in 2 % steps; a prediction agrees when a detection lies within
    ZOOM_GATE_PX of it scaled. None unless the best factor has at least ``needed``
    agreements and no factor more than 10 % away does nearly as well (an answer a
    repetitive layout could give at two zooms is not trusted).
    """
    if len(pixels) == 0 or len(predicted) == 0:
        return None
    tree = cKDTree(pixels)
    scales = np.geomspace(0.5, 2.0, 71)
    offsets = predicted - centre
    counts = np.empty(len(scales), dtype=np.int64)
    for number, scale in enumerate(scales):
        distance, _ = tree.query(centre + scale * offsets, distance_upper_bound=ZOOM_GATE_PX)
        counts[number] = np.count_nonzero(np.isfinite(distance))
    best = int(np.argmax(counts))
    far = np.abs(np.log(scales / scales[best])) > 0.1
    if counts[best] < needed or (far.any() and counts[far].max() >= 0.8 * counts[best]):
        return None
    return float(scales[best])


def frame_mode_variance(prediction_gate_px: float) -> float:
    """Return the prediction variance px^2 whose 99.9 % gate is ``prediction_gate_px``."""
    return prediction_gate_px ** 2 / float(chdtri(2, 1.0 - DEFAULT_GATE_PROBABILITY))
