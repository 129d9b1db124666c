"""Square markers without ids (issue 19): tags whose five points key nothing in the index."""

import numpy as np

from uncal_localizer.core.association import build_index, localize_anonymous
from uncal_localizer.core.association.cold_start import verify_from_pose
from uncal_localizer.core.association.squares import image_squares, map_squares
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.rotations import exp_so3

CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [0.0, 0.0]]) * 0.08


def _stairs(steps: int, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """Return a tag on each riser and each tread of a staircase (x across, y up it)."""
    rng = np.random.default_rng(seed)
    tags = []
    for k in range(steps):
        x = rng.uniform(-0.4, 0.4) * jitter
        riser = np.column_stack((x + CORNERS[:, 0], np.full(5, 0.3 * k),
                                 0.2 * k + 0.1 + CORNERS[:, 1]))
        tread = np.column_stack((x + 0.3 * jitter + CORNERS[:, 0],
                                 0.3 * k + 0.15 + CORNERS[:, 1], np.full(5, 0.2 * (k + 1))))
        tags += [riser, tread]
    return np.vstack(tags)


def _rotation(camera: np.ndarray, target: np.ndarray, rng) -> np.ndarray:
    """Return a camera rotation looking from ``camera`` at ``target`` (slightly turned)."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack((right, down, forward)) @ exp_so3(rng.normal(0.0, 0.02, 3))


def _view(points: np.ndarray, camera: np.ndarray, target: np.ndarray, rng, f: float = 500.0):
    rotation = _rotation(camera, target, rng)
    cam = (points - camera) @ rotation.T
    pixels = f * cam[:, :2] / cam[:, 2:3] + [320.0, 240.0]
    seen = (cam[:, 2] > 0) & np.all((pixels > 0) & (pixels < [640, 480]), axis=1)
    return pixels + rng.normal(0.0, 0.3, pixels.shape), seen


def _staircase_in_part(jitter: float = 0.0) -> tuple:
    """Return (index, camera, target, pixels, visible rows): three of six steps in view."""
    points = _stairs(6, jitter=jitter)
    index = build_index(np.arange(len(points)), points)
    camera, target = np.array([0.9, 0.2, 1.3]), np.array([0.0, 0.75, 0.45])
    pixels, seen = _view(points, camera, target, np.random.default_rng(3), f=400.0)
    visible = np.flatnonzero(seen)
    return index, camera, target, pixels[visible], visible


def test_map_and_image_squares_are_found():
    points = _stairs(4, jitter=1.0)
    squares = map_squares(points)
    assert len(squares.rows) == 8
    assert set(squares.rows[:, 4].tolist()) == set(range(4, len(points), 5))
    pixels, seen = _view(points, np.array([1.2, -1.0, 1.2]), np.array([0.0, 0.6, 0.4]),
                         np.random.default_rng(1))
    assert seen.all()
    found = image_squares(pixels)
    assert set(range(4, len(points), 5)) <= set(found[:, 4].tolist())
    for row in found[np.isin(found[:, 4], np.arange(4, len(points), 5))]:
        assert set(row[:4].tolist()) == set(range(row[4] - 4, row[4]))
    # A landmark map without squares has none.
    assert len(map_squares(np.random.default_rng(2).uniform(0, 5, (200, 3))).rows) == 0


def test_anonymous_tags_on_many_planes_are_localized():
    # Each tag alone on its plane: no complete coplanar group of five keys the index.
    points = _stairs(4, jitter=1.0)
    index = build_index(np.arange(len(points)), points)
    camera = np.array([1.2, -1.0, 1.2])
    pixels, seen = _view(points, camera, np.array([0.0, 0.6, 0.4]), np.random.default_rng(1))
    result = localize_anonymous(index, pixels[seen], (640, 480), sigma_px=0.5,
                                time_budget_s=5.0)
    assert result.status == 'localized', result.stats
    assert np.linalg.norm(result.pose.camera_position - camera) < 0.05
    truth = np.flatnonzero(seen)
    matched = result.association >= 0
    assert np.array_equal(result.association[matched], truth[matched])


def test_a_regular_staircase_seen_in_part_is_ambiguous():
    # Identical tags on identical steps: a view of three steps of six fits the steps one
    # further up as well (a rigid motion of the map takes one set onto the other).
    index, camera, _, pixels, visible = _staircase_in_part()
    assert 10 <= len(visible) < len(index.positions)
    result = localize_anonymous(index, pixels, (640, 480), sigma_px=0.5,
                                time_budget_s=5.0)
    assert result.status != 'localized' or np.linalg.norm(
        result.pose.camera_position - camera) < 0.05
    assert result.status == 'ambiguous', result.status


def test_a_whole_square_anchors_the_prediction_wider_than_its_corners():
    # Every tag anonymous and the predicted pixels 20 px uncertain (the shared pose),
    # wider than a tag's corners are apart but not than the tags: corner by corner all is
    # ambiguous; one image square against the predicted squares is not, and conditions
    # the rest.
    from uncal_localizer.anonymous import AnonymousAssociator
    from uncal_localizer.core.cameras import make_camera_model
    from uncal_localizer.core.candidate import Intrinsics
    from uncal_localizer.maps.landmark_map import LandmarkMap

    points = _stairs(4, jitter=1.0)
    ids = np.arange(len(points)) + 100
    associator = AnonymousAssociator(LandmarkMap(ids, points, anonymous_ids=ids), None)
    camera = np.array([1.2, -1.0, 1.2])
    rng = np.random.default_rng(1)
    pixels, seen = _view(points, camera, np.array([0.0, 0.6, 0.4]), rng)
    assert seen.all()
    forward = (np.array([0.0, 0.6, 0.4]) - camera) / np.linalg.norm([-1.2, 1.6, -0.8])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    rotation = np.stack((right, np.cross(forward, right), forward))
    model = make_camera_model('free')
    params = model.pack(Intrinsics(500.0, 500.0, 320.0, 240.0))
    covariance = np.diag([1e-4] * 3 + [2.5e-3] * 3 + [1.0] * (len(params)))
    shifted = pixels + [14.0, -9.0]  # the pose error the covariance allows
    answer = associator.by_prediction(rotation, camera, model, params, covariance, shifted,
                                      np.full(len(pixels), 0.09), (640, 480))
    assert answer.associated >= 0.9 * len(pixels), answer
    matched = answer.landmark_ids >= 0
    assert np.array_equal(answer.landmark_ids[matched], ids[matched])


def test_a_known_pose_on_a_regular_staircase_is_verified_ambiguous():
    # The true pose proposes the true association, and the steps one further up fit as
    # well: the verification of a proposed pose refuses the twin as the cold start does.
    index, camera, target, pixels, visible = _staircase_in_part()
    rotation = _rotation(camera, target, np.random.default_rng(3))  # _view's rotation
    start = Candidate(rotation, -rotation @ camera, Intrinsics(400.0, 400.0, 320.0, 240.0))
    result = verify_from_pose(index, pixels, (640, 480), start, sigma_px=0.5)
    assert result.status == 'ambiguous' and result.pose is None
    # Jittered steps have no twin: the same check localizes.
    index, camera, target, pixels, visible = _staircase_in_part(jitter=1.0)
    result = verify_from_pose(index, pixels, (640, 480), start, sigma_px=0.5)
    assert result.status == 'localized'
    assert np.linalg.norm(result.pose.camera_position - camera) < 0.05
    matched = result.association >= 0
    assert np.array_equal(result.association[matched], visible[matched])
