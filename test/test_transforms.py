"""TF maths (compose, invert, interpolate, covariance through a mount) and the TF tree."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp
from uncal_localizer.core.transforms import (carry_covariance, compose, interpolate, invert,
                                             make_transform, pose_error,
                                             translation_quaternion)
from uncal_localizer.nav.tf_tree import TransformLookupError, TransformTree


def _random_transform(rng) -> np.ndarray:
    return make_transform(rng.normal(size=3), Rotation.random(random_state=rng).as_quat())


def test_make_and_split_round_trip_and_normalise():
    rng = np.random.default_rng(1)
    transform = _random_transform(rng)
    translation, quaternion = translation_quaternion(transform)
    again = make_transform(translation, 3.0 * quaternion)  # scaled: normalised
    np.testing.assert_allclose(again, transform, atol=1e-12)
    with pytest.raises(ValueError, match='not a rotation'):
        make_transform([0, 0, 0], [0, 0, 0, 0])
    with pytest.raises(ValueError, match='not finite'):
        make_transform([np.nan, 0, 0], [0, 0, 0, 1])


def test_invert_and_compose_agree_with_matrix_algebra():
    rng = np.random.default_rng(2)
    a, b, c = (_random_transform(rng) for _ in range(3))
    np.testing.assert_allclose(invert(a), np.linalg.inv(a), atol=1e-12)
    np.testing.assert_allclose(compose(a, b, c), a @ b @ c, atol=1e-12)
    np.testing.assert_allclose(compose(a, invert(a)), np.eye(4), atol=1e-12)


def test_interpolate_matches_scipy_slerp_and_lerp():
    rng = np.random.default_rng(3)
    before, after = _random_transform(rng), _random_transform(rng)
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix([before[:3, :3], after[:3, :3]]))
    for fraction in (0.0, 0.25, 0.5, 0.9, 1.0):
        result = interpolate(before, after, fraction)
        np.testing.assert_allclose(result[:3, :3], slerp(fraction).as_matrix(), atol=1e-9)
        np.testing.assert_allclose(
            result[:3, 3], before[:3, 3] + fraction * (after[:3, 3] - before[:3, 3]))


def test_carried_covariance_matches_monte_carlo_of_the_mount():
    """Sample camera poses from their covariance; the base poses' spread is J P J^T."""
    rng = np.random.default_rng(4)
    map_from_camera = _random_transform(rng)
    camera_from_base = make_transform([0.1, -0.3, -0.5], [0.5, -0.5, 0.5, 0.5])
    root = rng.normal(size=(6, 6)) * np.array([0.02] * 3 + [0.01] * 3)
    covariance = root @ root.T
    predicted = carry_covariance(covariance, map_from_camera, camera_from_base)
    map_from_base = compose(map_from_camera, camera_from_base)
    errors = []
    for delta in rng.multivariate_normal(np.zeros(6), covariance, size=20000):
        sample = np.eye(4)
        sample[:3, :3] = Rotation.from_rotvec(delta[3:]).as_matrix() @ map_from_camera[:3, :3]
        sample[:3, 3] = map_from_camera[:3, 3] + delta[:3]
        errors.append(pose_error(compose(sample, camera_from_base), map_from_base))
    sampled = np.cov(np.asarray(errors).T)
    scale = np.sqrt(np.outer(np.diag(predicted), np.diag(predicted)))
    np.testing.assert_allclose(sampled / scale, predicted / scale, atol=0.05)
    # The lever arm matters: without it the base position spread is understated.
    assert np.trace(predicted[:3, :3]) > 1.2 * np.trace(covariance[:3, :3])


def test_identity_mount_leaves_covariance_unchanged():
    covariance = np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(
        carry_covariance(covariance, make_transform([1, 2, 3], [0, 0, 0, 1]), np.eye(4)),
        covariance)


def _planar(x: float, yaw: float) -> np.ndarray:
    return make_transform([x, 0.0, 0.0], Rotation.from_euler('z', yaw).as_quat())


def test_tree_composes_a_chain_and_interpolates_between_stamps():
    tree = TransformTree()
    mount = make_transform([0.2, 0.0, 0.5], [-0.5, 0.5, -0.5, 0.5])
    tree.set_transform('base_link', 'camera', 0, mount, static=True)
    tree.set_transform('odom', 'base_link', 1_000_000_000, _planar(1.0, 0.0))
    tree.set_transform('odom', 'base_link', 2_000_000_000, _planar(3.0, 0.4))
    tree.set_transform('map', 'odom', 1_500_000_000, _planar(-1.0, 0.0))
    tree.set_transform('map', 'odom', 1_500_000_001, _planar(-1.0, 0.0))
    at = 1_500_000_000
    expected_base = _planar(2.0, 0.2)
    np.testing.assert_allclose(tree.lookup('odom', 'base_link', at), expected_base, atol=1e-12)
    np.testing.assert_allclose(tree.lookup('odom', 'camera', at),
                               expected_base @ mount, atol=1e-12)
    np.testing.assert_allclose(tree.lookup('camera', 'odom', at),
                               np.linalg.inv(expected_base @ mount), atol=1e-12)
    np.testing.assert_allclose(tree.lookup('map', 'camera', at),
                               _planar(-1.0, 0.0) @ expected_base @ mount, atol=1e-12)
    np.testing.assert_allclose(tree.lookup('/base_link', 'camera', 123), mount)
    assert tree.lookup('odom', 'odom', 5).tolist() == np.eye(4).tolist()


def test_tree_refuses_extrapolation_and_unknown_frames():
    tree = TransformTree()
    tree.set_transform('odom', 'base_link', 1_000_000_000, _planar(1.0, 0.0))
    tree.set_transform('odom', 'base_link', 2_000_000_000, _planar(2.0, 0.0))
    with pytest.raises(TransformLookupError, match='extrapolation into the future'):
        tree.lookup('odom', 'base_link', 2_000_000_001)
    with pytest.raises(TransformLookupError, match='extrapolation into the past'):
        tree.lookup('odom', 'base_link', 999_999_999)
    np.testing.assert_allclose(tree.lookup('odom', 'base_link', 0), _planar(2.0, 0.0))
    with pytest.raises(TransformLookupError, match="'camera' has not been received"):
        tree.lookup('odom', 'camera', 1_500_000_000)
    tree.set_transform('elsewhere', 'other', 0, np.eye(4), static=True)
    with pytest.raises(TransformLookupError, match='not connected'):
        tree.lookup('odom', 'other', 1_500_000_000)
    with pytest.raises(ValueError, match='two different frames'):
        tree.set_transform('a', 'a', 0, np.eye(4))


def test_tree_forgets_history_older_than_its_cache():
    tree = TransformTree(cache_s=1.0)
    for second in range(5):
        tree.set_transform('odom', 'base_link', second * 1_000_000_000, _planar(second, 0.0))
    assert tree.latest_stamp('base_link') == 4_000_000_000
    tree.lookup('odom', 'base_link', 3_500_000_000)
    with pytest.raises(TransformLookupError, match='past'):
        tree.lookup('odom', 'base_link', 2_500_000_000)
