"""
The cold start's verification of one hypothesis: guided matching, fits, extension, repair.

Step 4 of ``cold_start``'s docstring, from a hypothesis' rough camera (``Checker.verify``):
guided matching (all map landmarks projected, mutual nearest detections within the coarse
gate: ``_guided``), a quick robust fit with square pixels (``_quick_fit``), rematch rounds
(REMATCH_GATES with REMATCH_MODELS; mutual nearest pairs as the fallback, MUTUAL_GATE),
the final fit with free internals (``solve_pose``: ``_fit``) and its tests
(``Checker._passes``: min_inliers, the CHI2_TAIL of the fit's chi^2, MIN_OFF_PLANE); then
the matches the others do not predict dropped (``Checker._without_misfits``), the
detections left out added (``Checker._extended``), and a suspect or weak pose refitted from
its least contested matches (``Checker._unless_repaired``). The same checker verifies the
five-point, the planar pair and the square-marker hypotheses, and the proposal of a known
pose (``cold_start.verify_from_pose``).

MIN_OFF_PLANE holds under planar motion too: with it relaxed to 0 (the mount fixes the
one-parameter family of one plane) 2 of the 3 poses it newly accepted had a wrong match
(bench rooms, seeds 19-21, M = 100 and 1,000, 3 s budget).

FIRST_FIT_SLACK, the first fit's slack below min_inliers, lives here; the ranking of the
hypotheses (``generation``) and the pair and square searches keep their hypotheses by it
too. EARLY_EXIT_MARGIN, which says when a pose is weak, is ``search``'s.
"""

from typing import Optional

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from .lookup import chi2_gate
from .search import Accepted, EARLY_EXIT_MARGIN
from ..cameras import make_camera_model
from ..candidate import Candidate
from ..errors import LocalizationError
from ..pose import PoseEstimate, solve_pose
from ..refine import refine

MAX_ASPECT_ERROR = 0.2  # |fy / fx - 1| (issue 19's gate)
# Free internals need depth: with fewer matched landmarks off the plane holding most of
# them, a wrong association still fits (bench rooms: fx 1040 for a true 460 px, 3.4 m off).
MIN_OFF_PLANE = 3
REMATCH_GATES = (3.0, 1.0, 1.0)  # x inlier_threshold_px: the rematch rounds
# A rematch round wider than this (x inlier_threshold_px) whose unique matches are fewer
# than the round's bar matches mutual nearest pairs instead. In a dense view two true
# landmarks often project within the wide round's 3 thresholds of each other and the
# unique rule drops both (bench rooms, M = 1,000, planar motion, seed 21: 6 of 12 true
# matches of a rough pose 2 px off dropped, the frame refused; 6-DOF, seed 19, frames 5
# and 12: 8 and 9 of 11-12 true matches kept from the TRUE camera, refused, while the
# rounds at the inlier threshold then found 10 unique ones). Mutual matching in every
# wide round also took a clutter detection next to a true one in a frame the unique rule
# localized right (planar, seed 19, M = 1,000): hence only as the fallback. The rounds at
# the inlier threshold keep the unique rule, and the final fit its tests.
MUTUAL_GATE = 1.0
# x inlier_threshold_px: the accepted pose's last rematch (``_extended``). 4, not 3: a
# pose of 11 right matches (bench room, M = 100, seed 20, frame 37) predicted the 12th
# landmark 17 px from its detection (the next detection 51 px away) and was published
# 0.14 m off, 3.9 x the error bound; with it the pose is within the bound. Seeds 19-21 at
# M = 100 and 19-20 at M = 1,000 are otherwise unchanged.
EXTEND_GATE = 4.0
# ``Checker._unless_repaired``: the least contested matches it refits (the free camera's
# 10 unknowns and two spare equations; frame 39 of seed 20, M = 1,000, keeps 7 of 10, the
# wrong one third most contested), then its rematch rounds (x the inlier threshold).
REPAIR_KEEP = 7
REPAIR_GATES = (3.0, 1.0)
REPAIR_MODELS = ('free', 'free')
# The camera models of the first fit and of the fit after each rematch. The first matches
# lie mostly on the group's plane, where free internals leave a one-parameter family of
# poses (the fit slid 1-4 m along it and never met the landmarks off the plane): square
# pixels and the principal point at the centre, as the rough pose, fix it until the wide
# rematch has found those landmarks.
REMATCH_MODELS = ('focal', 'focal', 'free', 'free')
# The first fit may start from this many matches fewer than min_inliers: the wide
# rematch of REMATCH_GATES finds the rest (the final pose still needs min_inliers).
FIRST_FIT_SLACK = 2
MIN_FIT_MATCHES = 6  # the free camera's 10 unknowns need 5 landmarks; one spare
QUICK_ITERATIONS = 15
# The final fit's chi^2 (sum of squared pixel errors / sigma^2, 2k - 10 dof) must not lie
# in this upper tail: one wrong match absorbed by the free internals shows up there
# (bench rooms: 2.2 px RMS at sigma 0.5 px, 0.9 m off).
CHI2_TAIL = 1e-4
# A 6-DOF pose whose chi^2 lies in this upper tail neither ends the search nor sets its bar
# (``search.Search``), and is not published (``localize_anonymous``) unless its least contested
# matches lead to a pose that is not (``Checker._unless_repaired``): two wrong matches among 11
# absorbed by the free internals leave no one match that the others fail to predict
# (bench rooms, M = 100, seed 20, frame 15: 0.46 m off, 6.6 x the error bound, 1.69 px
# RMS, chi^2 31.2 on 12 dof, upper tail 1.8e-3; the largest leave-one-out drop 11.2
# sigma^2, the wrong pair's leave-two-out drop 17.9, third of 55 pairs). True poses fall
# in the tail as often as its share (bench rooms, seeds 19-21 M = 100 and 19-20 M =
# 1,000: 2 of 190, at 5.7e-3 and 6.0e-3); a live track refused so starts a frame later.
SUSPECT_TAIL = 0.01
# A match whose deletion lowers the final fit's residual sum by more than chi2(2)'s point
# at this tail over the number of matches is dropped (``Checker._without_misfits``).
MISFIT_TAIL = 0.01


def _in_front(candidate: Candidate, positions: np.ndarray) -> tuple:
    """Return (pinhole projections (k, 2), map indices (k,)) of the landmarks in front."""
    cam = positions @ candidate.rotation.T + candidate.translation
    front = cam[:, 2] > 1e-9
    if not front.any():
        return np.zeros((0, 2)), np.zeros(0, np.int64)
    k = candidate.intrinsics
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        proj = np.column_stack((k.fx * cam[front, 0] / cam[front, 2] + k.u0,
                                k.fy * cam[front, 1] / cam[front, 2] + k.v0))
    return proj, np.flatnonzero(front)


def _guided(candidate: Candidate, positions: np.ndarray, pixels: np.ndarray, gate: float,
            tree: cKDTree, mutual: bool = False) -> np.ndarray:
    """
    Return (n,) map index per detection, or -1: the one landmark within ``gate``, unique.

    ``mutual``: instead, a detection and a landmark that are each other's nearest within
    ``gate`` (for the rough pose's coarse gate: at M = 1,000 a rough pose projects many
    landmarks close together, and uniqueness within 32 px left 4-7 of 12 true matches).
    """
    association = np.full(len(pixels), -1, dtype=np.int64)
    proj, landmark = _in_front(candidate, positions)
    if not len(landmark):
        return association
    # Only landmarks projected within ``gate`` of the detections' bounding box can match
    # (at M = 1,000 a few dozen of the landmarks in front: the trees stay small).
    low, high = pixels.min(axis=0) - gate, pixels.max(axis=0) + gate
    with np.errstate(invalid='ignore'):
        near = np.isfinite(proj).all(axis=1) & np.all((proj >= low) & (proj <= high), axis=1)
    proj, landmark = proj[near], landmark[near]
    if not len(proj):
        return association
    if mutual:
        _, det = tree.query(proj, distance_upper_bound=gate)
        _, back = cKDTree(proj).query(pixels, distance_upper_bound=gate)
        for i in np.flatnonzero(det < len(pixels)):
            if back[det[i]] == i:
                association[det[i]] = landmark[i]
        return association
    dist, det = tree.query(proj, k=min(2, len(pixels)), distance_upper_bound=gate)
    dist = dist.reshape(len(proj), -1)
    det = det.reshape(len(proj), -1)
    hit = np.isfinite(dist[:, 0])
    clear = hit if dist.shape[1] == 1 else hit & ~np.isfinite(dist[:, 1])
    for i in np.flatnonzero(clear):
        d = int(det[i, 0])
        if association[d] == -1:
            association[d] = landmark[i]
        else:
            association[d] = -2  # two landmarks claim it: leave it out
    association[association == -2] = -1
    return association


def _plausible(pose, image_size: tuple, positions: np.ndarray) -> bool:
    """Say whether a camera (PoseEstimate or Candidate) passes issue 19's gates."""
    k = pose.intrinsics
    if not (k.fx > 0.0 and k.fy > 0.0) or abs(k.fy / k.fx - 1.0) >= MAX_ASPECT_ERROR:
        return False
    if not (0.0 <= k.u0 <= image_size[0] and 0.0 <= k.v0 <= image_size[1]):
        return False
    depth = positions @ pose.rotation[2] + pose.translation[2]
    return bool(np.all(depth > 0.0))


def _fit(positions, pixels, association, start, image_size, threshold, rng, mount=None):
    """Return (solve_pose's estimate, kept association) from ``start``, or (None, None)."""
    used = np.flatnonzero(association >= 0)
    try:
        if mount is None:
            pose = solve_pose(positions[association[used]], pixels[used], prior=start,
                              model='free', image_size=image_size,
                              inlier_threshold_px=threshold, rng=rng)
        else:
            pose = solve_pose(positions[association[used]], pixels[used], prior=start,
                              model='free', image_size=image_size,
                              inlier_threshold_px=threshold, rng=rng, motion='planar',
                              camera_in_base=mount)
    except LocalizationError:
        return None, None
    if pose.status != 'converged' or not _plausible(pose, image_size,
                                                    positions[association[used]]):
        return None, None
    kept = association.copy()
    kept[used[~pose.inliers]] = -1
    return pose, kept


def _quick_fit(positions, pixels, association, start: Candidate, model, image_size,
               threshold):
    """
    Return (camera, kept association) of a robust refinement from ``start``, or (None, None).

    The verification's fit: one Levenberg-Marquardt run with a redescending (Cauchy) loss
    over pose + free internals, the plausibility gates, the detections within
    ``threshold`` kept. (solve_pose's RANSAC fallback and distortion test would cost
    tens of ms a hypothesis; the accepted pose is refitted by solve_pose at the end.)
    """
    used = np.flatnonzero(association >= 0)
    if len(used) < MIN_FIT_MATCHES:
        return None, None
    points = positions[association[used]]
    if np.count_nonzero(points @ start.rotation[2] + start.translation[2] > 0.0) < len(used):
        return None, None
    try:
        result = refine(points, pixels[used], start, model, robust_loss='cauchy',
                        loss_scale_px=0.5 * threshold, max_iterations=QUICK_ITERATIONS)
    except (LocalizationError, np.linalg.LinAlgError, ValueError):
        return None, None
    camera = result.candidate
    if not np.isfinite(result.params).all() or not _plausible(camera, image_size, points):
        return None, None
    residual = result.residuals
    within = residual[:, 0] ** 2 + residual[:, 1] ** 2 < threshold ** 2
    kept = association.copy()
    kept[used[~within]] = -1
    return camera, kept


class Checker:
    """
    Verify one hypothesis (steps 1-4 of ``cold_start``'s docstring) against the detections.

    One checker a frame (``cold_start._checker``) verifies every kind of hypothesis (the
    index's five-point groups, planar motion's pairs, square markers, a known pose's
    proposal) by the same tests: an accepted pose means the same whichever search found it.
    """

    def __init__(self, index, pixels, tree, image_size, centre, diagonal, coarse,
                 inlier_threshold_px, min_inliers, sigma_px, rng, mount=None, floor=None):
        self.index, self.pixels, self.tree = index, pixels, tree
        self.image_size, self.centre, self.diagonal = image_size, centre, diagonal
        self.coarse, self.threshold = coarse, inlier_threshold_px
        self.min_inliers, self.sigma_px, self.rng = min_inliers, sigma_px, rng
        # ``min_inliers`` is the accepted pose's bar (MAX_CLUTTER_SHARE included); ``floor``
        # the caller's min_inliers without the clutter rule. Planar motion holds the
        # matches before the final fit to the floor only: see ``verify``.
        self.floor = min_inliers if floor is None else min(floor, min_inliers)
        self.models = {name: make_camera_model(name, image_size=image_size)
                       for name in set(REMATCH_MODELS)}
        self.mount = mount
        self.full_fits = 0

    def verify(self, rough: Candidate) -> Optional[Accepted]:
        """
        Return the accepted pose a hypothesis' rough camera ``rough`` leads to, or None.

        (The rough camera comes from the hypothesis' homography: ``generation._rough_poses``.)
        """
        pixels, positions = self.pixels, self.index.positions
        # Planar motion: the rounds before the final fit need only the floor. Their
        # square-pixel fits drop true matches the free internals of the final fit
        # explain (bench rooms, seed 19, M = 1,000, the principal point 10 px off centre:
        # frame 19 kept 9 of 12 true matches from the true camera, frame 15's true pair
        # hypothesis 9 in the wide rematch and all 12 a round later), and the extension
        # after the final fit finds them again; the accepted pose is held to the full bar.
        bar = self.min_inliers if self.mount is None else self.floor
        association = _guided(rough, positions, pixels, self.coarse, self.tree, mutual=True)
        if np.count_nonzero(association >= 0) < bar - FIRST_FIT_SLACK:
            return None
        self.full_fits += 1
        pose, association = self._refitted(rough, association, bar)
        if pose is None:
            return None
        if self.mount is not None:
            # Planar motion: extended first, then tested (``_extended``'s refit passes the
            # same tests); frame 14 of the same run: 11 of 12 true matches from the true
            # camera, 2 off the main plane (MIN_OFF_PLANE 3); extended, all 12.
            accepted = self._extended(Accepted(pose, association))
            return accepted if self._passes(accepted.pose, accepted.association) else None
        if not self._passes(pose, association):
            return None
        pose, association = self._without_misfits(pose, association)
        if pose is None or not self._passes(pose, association):
            return None
        extended = self._extended(Accepted(pose, association))
        if extended.pose is not pose:
            pose, association = self._without_misfits(extended.pose, extended.association)
            if pose is None or not self._passes(pose, association):
                return None
            extended = Accepted(pose, association)
        return self._unless_repaired(extended)

    def _refitted(self, start: Candidate, association: np.ndarray, bar: int,
                  gates: tuple = REMATCH_GATES, models: tuple = REMATCH_MODELS[1:]) -> tuple:
        """
        Return (solve_pose's estimate, association) from first matches, or Nones.

        The first matches are fitted with the focal model (they may lie on one plane). A
        fit of them can predict the others a few thresholds off: match wide first
        (``gates``, x the inlier threshold), then at the inlier threshold, refitting each
        time with the round's model; then the final fit (``_fit``).
        """
        positions, pixels = self.index.positions, self.pixels
        camera, association = _quick_fit(positions, pixels, association, start,
                                         self.models[REMATCH_MODELS[0]], self.image_size,
                                         self.threshold)
        if camera is None:
            return None, None
        for gate, name in zip(gates, models):
            association = _guided(camera, positions, pixels, gate * self.threshold, self.tree)
            if gate > MUTUAL_GATE and np.count_nonzero(association >= 0) < bar:
                association = _guided(camera, positions, pixels, gate * self.threshold,
                                      self.tree, mutual=True)
            if np.count_nonzero(association >= 0) < bar:
                return None, None
            camera, association = _quick_fit(positions, pixels, association, camera,
                                             self.models[name], self.image_size,
                                             self.threshold)
            if camera is None:
                return None, None
        return _fit(positions, pixels, association, camera, self.image_size, self.threshold,
                    self.rng, self.mount)

    def _unless_repaired(self, accepted: Accepted) -> Accepted:
        """
        Return the pose a suspect or weak one leads to from its least contested matches.

        A 6-DOF pose that is suspect (SUSPECT_TAIL) or weak (explaining fewer than
        min_inliers + EARLY_EXIT_MARGIN, published only when its search completes) may
        hold detections shifted to a neighbouring landmark, with the free internals bent
        to fit them (bench rooms, seed 20: M = 100, frame 15, two matched to landmarks
        16-20 px from their own, 0.46 m off; M = 1,000 with a 30 s budget, frame 39, one
        24 px off, 0.40 m off). Each match is contested by the nearest other landmark's
        prediction to its detection, or other detection to its landmark's prediction;
        the REPAIR_KEEP least contested are refitted as a hypothesis' first matches are
        (the focal model: they may lie on one plane, as frame 15's do), matched again
        (REPAIR_GATES, the free model), refitted, extended and tested as verify does
        (frame 15: the 12 true matches, 0.08 m off; frame 39: 11, 0.035 m). The result
        replaces the pose when it passes, is not suspect and explains as many as a
        suspect pose or more than a weak one.
        """
        weak = self.mount is None and accepted.support < self.min_inliers + EARLY_EXIT_MARGIN
        if not (self.suspect(accepted) or weak):
            return accepted
        positions, pixels = self.index.positions, self.pixels
        old = accepted.association
        proj, landmark = _in_front(accepted.pose, positions)
        where = np.full(len(positions), -1, dtype=np.int64)
        where[landmark] = np.arange(len(landmark))
        used = np.flatnonzero(old >= 0)
        rival = np.full(len(used), np.inf)
        for row, i in enumerate(used):
            own = where[old[i]]
            to_landmarks = np.linalg.norm(proj - pixels[i], axis=1)
            to_landmarks[own] = np.inf
            to_detections = np.linalg.norm(pixels - proj[own], axis=1)
            to_detections[i] = np.inf
            rival[row] = min(to_landmarks.min(initial=np.inf), to_detections.min())
        keep = np.full_like(old, -1)
        least = used[np.argsort(-rival, kind='stable')[:REPAIR_KEEP]]
        keep[least] = old[least]
        pose, rematched = self._refitted(accepted.pose.as_candidate(), keep,
                                         self.min_inliers - FIRST_FIT_SLACK, REPAIR_GATES,
                                         REPAIR_MODELS)
        if pose is None:
            return accepted
        # Extended before it is tested (as planar motion's verification does): the refit
        # of the uncontested matches can leave one of the frame's true ones a few
        # thresholds out (seed 20, M = 1,000, frame 39: 9 of 12).
        repaired = self._extended(Accepted(pose, rematched))
        if not self._passes(repaired.pose, repaired.association):
            return accepted
        pose, rematched = self._without_misfits(repaired.pose, repaired.association)
        if pose is None or not self._passes(pose, rematched):
            return accepted
        repaired = Accepted(pose, rematched)
        need = accepted.support + (0 if self.suspect(accepted) else 1)
        if self.suspect(repaired) or repaired.support < need:
            return accepted
        return repaired

    def _without_misfits(self, pose: PoseEstimate, association: np.ndarray) -> tuple:
        """
        Return (pose, association) without the matches the others do not predict, or Nones.

        Each match is weighed by how much its deletion lowers the residual sum (a least-
        squares refit of the free camera without it, at the known ``sigma_px``), against
        chi2(2) at MISFIT_TAIL over the number of matches; the worst one beyond is dropped
        and the pose refitted, until none is (or fewer than min_inliers are left: None).
        The chi^2 test of the whole fit misses one wrong match the free internals absorb
        (bench rooms, M = 100, seed 20, frame 36: a clutter detection matched to a
        landmark with 12 true matches, 1.72 px RMS, 0.18 m off, 3.5 x the error bound;
        refitted without it the others predict it 32 px away and the sum drops by 21
        sigma^2; the true matches' largest drop 17, 8.5 once it is gone).
        """
        positions, pixels = self.index.positions, self.pixels
        model = self.models['free']
        while True:
            used = np.flatnonzero(association >= 0)
            points, seen = positions[association[used]], pixels[used]
            start = pose.as_candidate()
            whole = refine(points, seen, start, model, robust_loss='linear', max_iterations=10)
            rss = float(np.sum(whole.residuals ** 2))
            drops = np.zeros(len(used))
            for i in range(len(used)):
                keep = np.arange(len(used)) != i
                part = refine(points[keep], seen[keep], whole.candidate, model,
                              robust_loss='linear', max_iterations=10)
                drops[i] = rss - float(np.sum(part.residuals ** 2))
            worst = int(np.argmax(drops))
            if drops[worst] / self.sigma_px ** 2 <= chi2.isf(MISFIT_TAIL / len(used), 2):
                return pose, association
            trial = association.copy()
            trial[used[worst]] = -1
            if np.count_nonzero(trial >= 0) < self.min_inliers:
                return None, None
            pose, association = _fit(positions, pixels, trial, pose.as_candidate(),
                                     self.image_size, self.threshold, self.rng, self.mount)
            if pose is None:
                return None, None

    def suspect(self, accepted: Accepted) -> bool:
        """
        Say whether a 6-DOF pose's chi^2 (2 k - 10 dof) lies in the SUSPECT_TAIL upper tail.

        Planar poses are never suspect: their fit has fewer unknowns, so the 6-DOF count
        of degrees of freedom puts true poses in that tail (seed 19, M = 100 and 1,000: 5
        of 80 true poses at 1.59-1.66 px), and PLANAR_EARLY_EXIT_MARGIN holds their
        absorbed wrong matches back.
        """
        if self.mount is not None:
            return False
        explained = accepted.support
        chi2_value = explained * accepted.pose.rms_px ** 2 / self.sigma_px ** 2
        return chi2_value > chi2_gate(SUSPECT_TAIL, 2 * explained - 10)

    def _passes(self, pose: PoseEstimate, association: np.ndarray) -> bool:
        """Say whether a final fit passes step 4's tests (min_inliers, chi^2, off-plane)."""
        explained = int(np.count_nonzero(association >= 0))
        if explained < self.min_inliers:
            return False
        dof = 2 * explained - 10
        if explained * pose.rms_px ** 2 / self.sigma_px ** 2 > chi2.isf(CHI2_TAIL, dof):
            return False  # residuals too large for the noise: a wrong match is being absorbed
        matched_planes = self.index.landmark_plane[association[association >= 0]]
        on_main = np.bincount(matched_planes[matched_planes >= 0]).max(initial=0)
        return len(matched_planes) - on_main >= MIN_OFF_PLANE

    def _extended(self, accepted: Accepted) -> Accepted:
        """
        Return the accepted pose refitted with the detections it left out, when they fit.

        The final fit of k matches can predict a landmark it did not use a few thresholds
        off (bench rooms, M = 100: 11 of 12 true matches, the 12th 10.8 px from its
        prediction, the pose 1.02 x the error bound). A detection that is the only one
        within EXTEND_GATE thresholds of exactly one unused landmark's prediction is
        added and the pose refitted from the accepted one; the refit is kept only when it
        keeps every match it had, explains more and passes the same tests (a clutter
        detection that does not fit is dropped by the refit's inlier threshold).
        """
        positions, pixels = self.index.positions, self.pixels
        old = accepted.association
        wide = _guided(accepted.pose, positions, pixels, EXTEND_GATE * self.threshold,
                       self.tree)
        add = (wide >= 0) & (old < 0) & ~np.isin(wide, old[old >= 0])
        if not add.any():
            return accepted
        trial = old.copy()
        trial[add] = wide[add]
        pose, kept = _fit(positions, pixels, trial, accepted.pose.as_candidate(),
                          self.image_size, self.threshold, self.rng, self.mount)
        if (pose is None or np.any(kept[old >= 0] != old[old >= 0])
                or np.count_nonzero(kept >= 0) <= np.count_nonzero(old >= 0)
                or not self._passes(pose, kept)):
            return accepted
        return Accepted(pose, kept)
