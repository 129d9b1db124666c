"""Planar-motion cold start without ids (issue 19): pair hypotheses, dense views, twins."""

import math

import numpy as np
import pytest

from uncal_localizer.core.association import build_index, localize_anonymous
from uncal_localizer.core.association.planar import (image_pairs, landmark_pairs,
                                                     pair_hypotheses)
from uncal_localizer.core.association.scenes import (anonymous_frame, PLANAR_MOUNT, ROOM,
                                                     room_map)
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.planar import planar_candidate, planar_crb, planar_from_candidate


def _error_and_bound(frame, positions, result) -> tuple:
    """Return the camera's (x, y) error and the planar model's bound on it (free internals)."""
    true = frame.truth_index >= 0
    x, y, yaw = planar_from_candidate(frame.camera, PLANAR_MOUNT)
    bound = planar_crb(x, y, yaw, frame.camera.intrinsics, positions[frame.truth_index[true]],
                       PLANAR_MOUNT)
    error = np.linalg.norm(result.pose.camera_position[:2] - frame.camera.camera_position[:2])
    return error, bound.position_rms


def _assert_localized_right(frame, positions, result) -> None:
    assert result.status == 'localized' and result.pose.method == 'planar'
    error, bound = _error_and_bound(frame, positions, result)
    assert error < 3.0 * bound
    matched = result.association >= 0
    assert np.count_nonzero(matched) >= 9
    assert np.array_equal(result.association[matched], frame.truth_index[matched])


def test_two_detections_of_two_landmarks_give_the_camera():
    # Exact pixels: one hypothesis of the true pairs is the camera (x, y, yaw and f) to
    # within what two regula falsi steps leave of the root (a rough pose: millimetres).
    positions = np.array([[4.0, 1.0, 2.1], [4.2, 2.5, 1.6], [5.0, 0.0, 0.7]])
    intrinsics = Intrinsics(500.0, 500.0, 320.0, 240.0)
    camera = planar_candidate(1.0, 1.5, 0.1, intrinsics, PLANAR_MOUNT)
    pixels = camera.project(positions)
    diagonal = math.hypot(640, 480)
    pairs = np.array([[0, 1], [1, 0], [0, 2]])
    hypotheses = pair_hypotheses(pixels, positions, PLANAR_MOUNT, (320.0, 240.0), diagonal,
                                 pairs, np.array([[0, 1]]))
    centres = -np.einsum('hji,hj->hi', hypotheses.rotation, hypotheses.translation)
    error = np.linalg.norm(centres - camera.camera_position, axis=1)
    best = int(np.argmin(error))
    assert error[best] < 0.005
    assert abs(hypotheses.focal[best] - 500.0) < 1.0
    assert np.allclose(hypotheses.rotation[best], camera.rotation, atol=1e-3)
    assert np.array_equal(pairs[hypotheses.landmarks[best]], [0, 1])
    # The pairs: nearest landmarks in 3-D both ways round, nearest detections once.
    assert {(0, 1), (1, 0)} <= set(map(tuple, landmark_pairs(positions, 1).tolist()))
    detections = image_pairs(pixels, diagonal, neighbours=1)
    assert np.all(detections[:, 0] < detections[:, 1])
    assert len(np.unique(detections, axis=0)) == len(detections)


def test_a_planar_frame_that_sees_no_complete_stored_group_is_localized():
    # The index stores co-visible groups of five: this frame sees none of them complete,
    # so no five-point hypothesis can be right; a pair of detections suffices here.
    positions = room_map(np.random.default_rng(1), 100)
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(27), positions, camera_in_base=PLANAR_MOUNT)
    seen = set(frame.truth_index[frame.truth_index >= 0].tolist())
    assert not any(set(group.tolist()) <= seen for group in index.groups)
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT)
    _assert_localized_right(frame, positions, result)


def test_a_dense_planar_view_keeps_its_close_image_pairs():
    # Bench room (seed 21, M = 1,000), frame 9: three pairs of true landmarks project
    # within 15 px of each other, so a rematch that drops every detection with a second
    # candidate within 3 thresholds kept 6 of 12 and the true hypothesis was refused.
    scale = math.sqrt(10.0)
    room = (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])
    positions = room_map(np.random.default_rng(21), 1000, room)
    index = build_index(np.arange(1000), positions)
    rng = np.random.default_rng([21, 2])
    for _ in range(10):
        frame = anonymous_frame(rng, positions, room=room, camera_in_base=PLANAR_MOUNT)
    true = frame.truth_index >= 0
    projected = frame.camera.project(positions[frame.truth_index[true]])
    gaps = np.linalg.norm(projected[:, None] - projected[None], axis=2)
    assert np.count_nonzero(gaps[np.triu_indices(len(gaps), 1)] < 15.0) >= 2
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT,
                                rng=np.random.default_rng(9))
    _assert_localized_right(frame, positions, result)


def test_a_symmetric_map_stays_ambiguous_under_planar_motion():
    # A half turn about the room's vertical axis keeps heights: the mount cannot tell the
    # twin poses apart, and the pair search finds both.
    half = room_map(np.random.default_rng(2), 50)
    lx, ly, _ = ROOM
    positions = np.vstack((half, half * [-1.0, -1.0, 1.0] + [lx, ly, 0.0]))
    index = build_index(np.arange(100), positions)
    frame = anonymous_frame(np.random.default_rng(5), positions, clutter=0.0, sigma_px=0.3,
                            camera_in_base=PLANAR_MOUNT)
    result = localize_anonymous(index, frame.pixels, frame.image_size, sigma_px=0.3,
                                time_budget_s=30.0, motion='planar',
                                camera_in_base=PLANAR_MOUNT)
    assert result.status == 'ambiguous'
    assert result.pose is None and np.all(result.association == -1)
    assert len(result.rivals) >= 2


@pytest.fixture(scope='module')
def bench_room_19():
    """Return (positions, room, index, first 20 planar frames) of the bench room, seed 19."""
    scale = math.sqrt(10.0)
    room = (ROOM[0] * scale, ROOM[1] * scale, ROOM[2])
    positions = room_map(np.random.default_rng(19), 1000, room)
    index = build_index(np.arange(1000), positions)
    rng = np.random.default_rng([19, 2])
    frames = [anonymous_frame(rng, positions, room=room, camera_in_base=PLANAR_MOUNT)
              for _ in range(20)]
    return positions, room, index, frames


@pytest.mark.parametrize('number', [14, 15, 19])
def test_a_true_planar_pose_is_extended_before_it_is_tested(bench_room_19, number):
    # Bench room (seed 19, M = 1,000; the camera's principal point 10 px off centre, fx
    # 2 % above fy), frames the old checker refused even with 5 s. Its rounds before the
    # final fit fit square pixels and a centred principal point and drop true matches;
    # they were held to the clutter rule's 10 of 16 detections: frame 15's true pair
    # hypothesis matched 9 in the wide rematch (12 one round later), frame 19 kept 9 from
    # the true camera itself. And the final pose was tested before its extension: frame
    # 14 kept 11 of 12 from the true camera, 2 off the main plane (MIN_OFF_PLANE 3). Now
    # those rounds need min_inliers only and the pose is extended, then tested.
    positions, _, index, frames = bench_room_19
    frame = frames[number]
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT,
                                rng=np.random.default_rng(number))
    _assert_localized_right(frame, positions, result)
    assert np.count_nonzero(result.association >= 0) == 12


def test_a_pose_explaining_one_detection_too_few_does_not_end_the_planar_search():
    # Bench room of seed 20, M = 100, frame 25: ten true matches on one side of the image
    # and a clutter detection matched to a landmark on the other, whose real detection
    # lay 75 px away; the free internals absorbed it (1.06 px RMS, 0.21 m off, 3.6 x its
    # bound, a 0.02 m std). Explaining 11, it ended the search before the true pose
    # explaining 12 was verified (EARLY_EXIT_MARGIN 2 above min_inliers 9); under
    # planar motion the search now goes on to 12 (PLANAR_EARLY_EXIT_MARGIN).
    positions = room_map(np.random.default_rng(20), 100, ROOM)
    index = build_index(np.arange(100), positions)
    rng = np.random.default_rng([20, 2])
    frames = [anonymous_frame(rng, positions, room=ROOM, camera_in_base=PLANAR_MOUNT)
              for _ in range(26)]
    frame = frames[25]
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT,
                                rng=np.random.default_rng(25))
    assert result.status in ('localized', 'ambiguous'), result.status
    if result.status == 'localized':
        _assert_localized_right(frame, positions, result)


def test_a_planar_search_cut_short_still_publishes_a_pose_of_two_beyond_the_bar():
    # PLANAR_EARLY_EXIT_MARGIN (3) keeps the search going past a pose explaining
    # min_inliers + 2, but a search cut short refused such a pose as well: at M = 1,000
    # (seeds 20-22, 1 s) 10 of 120 true poses, all found in 1.7-2.6 s with time to spare.
    # Cut deterministically here by the verification count (seed 22, M = 100, frame 8).
    positions = room_map(np.random.default_rng(22), 100, ROOM)
    index = build_index(np.arange(100), positions)
    rng = np.random.default_rng([22, 2])
    frames = [anonymous_frame(rng, positions, room=ROOM, camera_in_base=PLANAR_MOUNT)
              for _ in range(9)]
    frame = frames[8]
    result = localize_anonymous(index, frame.pixels, frame.image_size, time_budget_s=30.0,
                                motion='planar', camera_in_base=PLANAR_MOUNT,
                                rng=np.random.default_rng(8), max_hypotheses=3)
    _assert_localized_right(frame, positions, result)
