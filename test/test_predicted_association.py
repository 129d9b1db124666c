"""
Association by prediction, its fast paths (issue 19): each gives what the plain one gives.

The prediction's covariance is kept factored (F F^T + diag) and the joint test solved by
Woodbury; the tracker keeps the propagation a predict() made for the update at the same
stamp; the pipeline merges the associated detections without re-validating clean arrays.
Each is checked against the dense or plain computation it replaces.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uncal_localizer.core.association.predicted import (_joint_nis, _joint_nis_factored,
                                                        associate, PixelCovariance,
                                                        predict_pixels, Predictor)
from uncal_localizer.core.cameras import make_camera_model, project_with_jacobian
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.tracking import Tracker, TrackerConfig
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.detections.frame import DetectionFrame
from uncal_localizer.pipeline import _combined
from uncal_localizer.simulation.scenarios import build


def _random_covariance(rng, m: int, r: int) -> PixelCovariance:
    return PixelCovariance(rng.normal(0.0, 2.0, (2 * m, r)), rng.uniform(0.0, 0.5, 2 * m))


def test_factored_joint_statistic_and_drops_equal_the_dense_ones():
    rng = np.random.default_rng(4)
    m, k = 12, 9
    covariance = _random_covariance(rng, m, 8)
    predicted = rng.uniform(0.0, 600.0, (m, 2))
    rows, cols = np.arange(k), rng.permutation(m)[:k]
    pixels = predicted[cols] + rng.normal(0.0, 3.0, (k, 2))
    variances = rng.uniform(0.2, 2.0, k)
    dense_nis, dense_drops = _joint_nis(predicted, covariance.dense(), pixels, variances,
                                        rows, cols, 0.0)
    nis, drops = _joint_nis_factored(predicted, covariance, pixels, variances, rows, cols, 0.0)
    assert nis == pytest.approx(dense_nis, rel=1e-9)
    np.testing.assert_allclose(drops, dense_drops, rtol=1e-8)
    # Below the limit no drops are computed, by either.
    assert _joint_nis_factored(predicted, covariance, pixels, variances, rows, cols,
                               nis + 1.0)[1] is None
    # Zero detector variance and no diagonal: Woodbury cannot divide, the dense test runs.
    flat = PixelCovariance(covariance.factor, np.zeros(2 * m))
    got, _ = _joint_nis_factored(predicted, flat, pixels, np.zeros(k), rows, cols, 0.0)
    want, _ = _joint_nis(predicted, flat.dense(), pixels, np.zeros(k), rows, cols, 0.0)
    assert got == want


def test_factored_association_equals_the_dense_one_with_a_dropped_pair():
    # The common-shift case of the joint test (see test_anonymous_pipeline), factored.
    predicted = np.array([[100.0 * i, 50.0 + 30.0 * i] for i in range(1, 7)])
    m = len(predicted)
    covariance = PixelCovariance(np.zeros((2 * m, 0)), np.full(2 * m, 0.01))
    covariance = covariance.with_common_shift(25.0, 0.0)
    np.testing.assert_allclose(covariance.dense(), 25.0 * np.kron(np.ones((m, m)), np.eye(2))
                               + 0.01 * np.eye(2 * m))
    pixels = predicted + [6.0, 0.0]
    pixels[3] = predicted[3] + [-6.0, 0.0]
    for joint in (covariance, covariance.dense()):
        answer = associate(predicted, joint, pixels, np.full(m, 0.25))
        assert answer.dropped_joint == 1 and answer.landmark.tolist() == [0, 1, 2, -1, 4, 5]
    # Random scenes with clutter: the same association, ambiguity and statistic.
    rng = np.random.default_rng(7)
    for _ in range(20):
        m, k = 15, 14
        covariance = _random_covariance(rng, m, 6).scaled(1.1, 0.3)
        predicted = rng.uniform(0.0, 300.0, (m, 2))
        pixels = np.vstack((predicted[:10] + rng.normal(0.0, 2.0, (10, 2)),
                            rng.uniform(0.0, 300.0, (k - 10, 2))))
        factored = associate(predicted, covariance, pixels, np.full(k, 1.0))
        dense = associate(predicted, covariance.dense(), pixels, np.full(k, 1.0))
        assert factored.landmark.tolist() == dense.landmark.tolist()
        assert factored.ambiguous.tolist() == dense.ambiguous.tolist()
        assert factored.dropped_joint == dense.dropped_joint
        assert factored.joint_nis == pytest.approx(dense.joint_nis, rel=1e-8, abs=1e-9)
    with pytest.raises(ValueError, match='joint_covariance'):
        associate(np.zeros((3, 2)), _random_covariance(rng, 2, 3), np.zeros((2, 2)), np.ones(2))


@pytest.mark.parametrize('singular', [False, True])
def test_predictor_gives_the_dense_prediction_and_follows_the_model(singular):
    rng = np.random.default_rng(2)
    points = rng.uniform([-3.0, -2.0, 4.0], [3.0, 2.0, 8.0], (25, 3))
    points[:3, 2] = -5.0  # behind the camera: not visible
    rotation = Rotation.from_euler('xyz', [0.2, -0.3, 0.4]).as_matrix()
    position = np.array([0.3, -0.2, 0.1])
    points = position + (rotation.T @ (points - position).T).T  # the same view, turned
    root = rng.normal(0.0, 0.01, (10, 10 if not singular else 4))
    covariance = root @ root.T
    predictor = Predictor(points)
    for model in (make_camera_model('free'), make_camera_model('square')):
        params = model.pack(Intrinsics(500.0, 505.0, 320.0, 240.0))
        size = 6 + model.n_internals
        pixels, joint, depth, rows = predictor(rotation, position, model, params,
                                               covariance[:size, :size],
                                               lambda p, d: d > 0.0)
        stacked, want_depth, jac = project_with_jacobian(points, rotation, position, model,
                                                         params)
        n = len(points)
        assert rows.tolist() == list(range(3, n))
        np.testing.assert_allclose(pixels, stacked.reshape(2, n).T)
        np.testing.assert_allclose(depth, want_depth)
        interleaved = np.empty((2 * len(rows), size))
        interleaved[0::2], interleaved[1::2] = jac[rows], jac[n + rows]
        want = interleaved @ covariance[:size, :size] @ interleaved.T
        np.testing.assert_allclose(joint.dense(), want, atol=1e-9 * np.abs(want).max())
    # A pose-only (6 x 6) covariance leaves the internals certain; the one-shot helper too.
    _, pose_only, _, _ = predict_pixels(points, rotation, position, model, params,
                                        covariance[:6, :6])
    interleaved = np.empty((2 * n, 6))
    interleaved[0::2], interleaved[1::2] = jac[:n, :6], jac[n:, :6]
    np.testing.assert_allclose(pose_only.dense(), interleaved @ covariance[:6, :6]
                               @ interleaved.T, atol=1e-9 * np.abs(want).max())


def _tracker_frames():
    scenario = build('smooth_zoom', 1.0)
    lm = scenario.landmark_map
    for frame in scenario.frames(0):
        index, found = lm.lookup(frame.ids)
        yield frame.stamp_ns, lm.positions[index[found]], frame.pixels[found]


def test_a_predict_before_the_update_changes_nothing():
    config = replace(TrackerConfig(), image_size=(640, 480))
    plain, predicted = Tracker('free', config), Tracker('free', config)
    for number, (stamp, points, pixels) in enumerate(_tracker_frames()):
        # Every other frame predicts at another stamp: what it kept must not be used.
        predicted.predict(stamp + 10_000_000 * (number % 2))
        want, got = plain.update(stamp, points, pixels), predicted.update(stamp, points, pixels)
        assert (want is None) == (got is None)
        if want is None:
            continue
        assert got.status == want.status
        np.testing.assert_array_equal(got.rotation, want.rotation)
        np.testing.assert_array_equal(got.translation, want.translation)
        np.testing.assert_array_equal(got.covariance, want.covariance)
    assert predicted.predict(stamp) is not None


def test_merging_associated_detections_validates_what_is_not_clean():
    identified = DetectionFrame(5, 'camera', np.array([3, 9]), np.array([[1.0, 2.0],
                                                                         [3.0, 4.0]]),
                                np.array([1.0, 2.0]))
    pixels = np.array([[10.0, 11.0], [12.0, 13.0], [14.0, 15.0]])
    merged = _combined(identified, pixels, np.array([0.5, 0.6, 0.7]), np.array([7, -1, 9]))
    assert merged.ids.tolist() == [3, 9, 7]  # 9 is identified already; -1 unmatched
    np.testing.assert_array_equal(merged.pixels, [[1.0, 2.0], [3.0, 4.0], [10.0, 11.0]])
    assert merged.sigmas.tolist() == [1.0, 2.0, 0.5]
    assert not merged.pixels.flags.writeable and not merged.ids.flags.writeable
    empty = DetectionFrame(5, 'camera', np.zeros(0, np.int64), np.zeros((0, 2)))
    alone = _combined(empty, pixels, None, np.array([4, 5, -1]))
    assert alone.ids.tolist() == [4, 5] and alone.sigmas is None
    # A repeated id or a bad pixel gets the frame's full validation and its refusal.
    with pytest.raises(MalformedMessageError, match='unique'):
        _combined(empty, pixels, None, np.array([4, 4, -1]))
    with pytest.raises(MalformedMessageError, match='finite'):
        _combined(empty, np.array([[np.nan, 1.0], [2.0, 3.0]]), None, np.array([1, 2]))


def _shifted_corners():
    """Five tag-like landmarks 25 px apart, predicted under a shared 20 px shift (std)."""
    predicted = np.array([[300.0, 200.0], [325.0, 200.0], [325.0, 225.0], [300.0, 225.0],
                          [312.5, 212.5], [500.0, 300.0], [530.0, 300.0]])
    shift = np.zeros((14, 2))
    shift[0::2, 0] = shift[1::2, 1] = 20.0
    joint = PixelCovariance(shift, np.full(14, 0.25))
    true_shift = np.array([14.0, -9.0])
    pixels = predicted[:5] + true_shift + np.random.default_rng(3).normal(0.0, 0.3, (5, 2))
    return predicted, joint, pixels, predicted[5:] + true_shift


def test_identified_detections_of_the_frame_condition_the_prediction():
    # A shared pose error wider than the landmarks' spacing puts every neighbour in every
    # gate: alone, each detection is ambiguous. Two identified detections of the frame
    # tell the shift, and the rest separate.
    predicted, joint, pixels, identified = _shifted_corners()
    alone = associate(predicted[:5], joint.subset(np.arange(5)), pixels, np.full(5, 0.09))
    assert alone.count == 0 and alone.ambiguous.all()
    given = associate(predicted, joint, pixels, np.full(5, 0.09),
                      known=(np.array([5, 6]), identified, np.full(2, 0.09)))
    assert given.landmark.tolist() == [0, 1, 2, 3, 4]
    # An identified detection the prediction cannot explain (a wrong id) is left out of
    # the conditioning, which then cannot tell the shift: nothing is guessed.
    wrong = associate(predicted, joint, pixels, np.full(5, 0.09),
                      known=(np.array([5]), identified[:1] + 400.0, np.full(1, 0.09)))
    assert wrong.count == 0
    with pytest.raises(ValueError, match='known must be'):
        associate(predicted, joint, pixels, np.full(5, 0.09),
                  known=(np.array([9]), identified[:1], np.full(1, 0.09)))


def test_ambiguous_detections_are_weighed_again_given_the_clear_pairs():
    # Three landmarks far apart are clear; the tag's corners are not, until the pairs of
    # those three have fixed the shared shift (step 5).
    predicted, joint, pixels, identified = _shifted_corners()
    far = np.array([[100.0, 400.0], [600.0, 80.0], [80.0, 60.0]])
    predicted = np.vstack((predicted[:5], far))
    shift = np.zeros((16, 2))
    shift[0::2, 0] = shift[1::2, 1] = 20.0
    joint = PixelCovariance(shift, np.full(16, 0.25))
    detections = np.vstack((pixels, far + (pixels[0] - predicted[0])))
    answer = associate(predicted, joint, detections, np.full(8, 0.09))
    assert answer.landmark.tolist() == list(range(8))
    assert not answer.ambiguous.any()
