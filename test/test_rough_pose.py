"""The rough pose re-solved from a hypothesis' own five pairs (``rough_pose``)."""

import math

import numpy as np
from scipy.spatial import cKDTree

from uncal_localizer.core.association import (build_index, cold_start, generation, lookup,
                                              verification)
from uncal_localizer.core.association.rough_pose import resolved_translations
from uncal_localizer.core.association.scenes import anonymous_frame, ROOM, room_map
from uncal_localizer.core.candidate import Candidate, Intrinsics


def test_the_translation_is_recovered_exactly_from_noise_free_pairs():
    rng = np.random.default_rng(5)
    count = 200
    rotation = np.linalg.qr(rng.normal(size=(count, 3, 3)))[0]
    points = rng.normal(size=(count, 5, 3))
    translation = rng.normal(size=(count, 3)) + [0.0, 0.0, 12.0]
    focal = rng.uniform(200.0, 900.0, count)
    cam = np.matmul(points, rotation.transpose(0, 2, 1)) + translation[:, None, :]
    image = focal[:, None, None] * cam[..., :2] / cam[..., 2:3]
    solved, own = resolved_translations(rotation, focal, points, image)
    assert np.allclose(solved, translation, atol=1e-9)
    assert np.all(own < 1e-6)
    # Five detections on one pixel fix no depth: NaN; a point behind the camera: inf.
    one_pixel = np.zeros((1, 5, 2))
    solved, own = resolved_translations(rotation[:1], focal[:1], points[:1], one_pixel)
    assert np.isnan(solved).all() and not np.isfinite(own[0])
    behind = points[:1].copy()
    behind[0, 0] = -rotation[0].T @ (translation[0] + [0.0, 0.0, 40.0])
    image_behind = image[:1].copy()
    _, own = resolved_translations(rotation[:1], focal[:1], behind, image_behind)
    assert own[0] == np.inf


def _bench_frame(number: int) -> tuple:
    """Return (index, frame): the anonymous bench's room (seed 19, M = 1,000), frame ``number``."""
    rng = np.random.default_rng(19)
    scale = math.sqrt(10.0)
    room = (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])
    positions = room_map(rng, 1000, room)
    index = build_index(np.arange(1000), positions)
    for _ in range(number + 1):
        frame = anonymous_frame(rng, positions, room=room)
    return index, frame


def _pooled_true(index, frame) -> tuple:
    """Return (support, error of the pose verified from it) of the pooled true hypotheses."""
    width, height = frame.image_size
    diagonal = math.hypot(width, height)
    keys = lookup.image_keys(frame.pixels, cold_start.IMAGE_NEIGHBOURS,
                             lookup.DEFAULT_RADIUS, 1.0,
                             cold_start.IMAGE_RING_NEIGHBOURS)
    rows, groups = lookup.query_hypotheses(index, keys, np.arange(len(keys.reach)))
    true_rows = rows[np.all(frame.truth_index[keys.rows[rows]] == index.groups[groups],
                            axis=1)]
    assert len(true_rows)
    owners = np.flatnonzero(np.isin(keys.orders, true_rows).any(axis=1))
    _, parts = generation.generate_chunk(index, frame.pixels, keys, owners, None, 9,
                                         (width / 2, height / 2), diagonal,
                                         cold_start.COARSE_GATE_SHARE * diagonal)
    source, pooled, support, focal, rotation, translation = (
        np.concatenate([p[k] for p in parts]) for k in range(6))
    true = np.flatnonzero(np.all(frame.truth_index[keys.rows[source]]
                                 == index.groups[pooled], axis=1))
    # The verification of the bench (min_inliers 9, 30 % clutter: 10 of 16 needed).
    check = verification.Checker(index, frame.pixels, cKDTree(frame.pixels), (width, height),
                                 (width / 2, height / 2), diagonal,
                                 cold_start.COARSE_GATE_SHARE * diagonal, 5.0,
                                 max(9, math.ceil(0.6 * len(frame.pixels) - 1e-9)), 1.0,
                                 np.random.default_rng(0))
    errors = []
    for row in true:
        accepted = check.verify(Candidate(rotation[row], translation[row], Intrinsics(
            focal[row], focal[row], width / 2, height / 2)))
        errors.append(np.inf if accepted is None else np.linalg.norm(
            accepted.pose.camera_position - frame.camera.camera_position))
    return support[true], np.asarray(errors)


def test_a_thin_group_whose_homography_pose_misses_its_own_points_is_kept():
    # Bench rooms (seed 19, M = 1,000), frame 9: the two true hypotheses' homography poses
    # miss their own detections by 50-130 px and explain 0-4 detections at every focal
    # length of the grid (cut before ranking: the frame was not found). With the
    # translation re-solved from the five pairs, one explains 9 and enters the pool; the
    # verification finds the camera from it. Frame 3: the homography pose passed the
    # screen (6 of the nearest 20) but explained 6 of all (cut); re-solved, 8 at 0.7 and
    # 0.99 diagonals (verified from the latter, whose five are 10 px off).
    for number, least in ((9, 9), (3, 8)):
        support, error = _pooled_true(*_bench_frame(number))
        assert len(support) and support.max() >= least
        assert error[support >= least].min() < 0.1
