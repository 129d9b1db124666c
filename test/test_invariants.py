"""Property tests of the three-point invariants of Eq. 5 and their predictions (Eq. 6)."""

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import (DegenerateConfigurationError, NonFiniteInputError,
                                         PointsBehindCameraError, ShapeMismatchError,
                                         TooFewLandmarksError)
from uncal_localizer.core.invariants import (choose_triplets, measured_invariants,
                                             predicted_invariants, Triplets)
from uncal_localizer.core.synthetic import random_scene

PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
seeds = st.integers(min_value=0, max_value=2 ** 32 - 1)
counts = st.integers(min_value=3, max_value=25)
focals = st.floats(min_value=20.0, max_value=20000.0)
offsets = st.floats(min_value=-5000.0, max_value=5000.0)


def random_pose(rng: np.random.Generator, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return any rotation and a translation that puts every point >= 0.5 in front."""
    rotation = Rotation.random(random_state=rng).as_matrix()
    cam = points @ rotation.T
    translation = rng.uniform(-3.0, 3.0, 3)
    translation[2] = 0.5 - cam[:, 2].min() + rng.uniform(0.0, 5.0)
    return rotation, translation


def project(rotation: np.ndarray, translation: np.ndarray, points: np.ndarray,
            intrinsics: Intrinsics) -> np.ndarray:
    """Project with Eq. 4."""
    return Candidate(rotation, translation, intrinsics).project(points)


@PROPERTY
@given(seed=seeds, n=counts, fx=focals, fy=focals, u0=offsets, v0=offsets)
def test_invariants_ignore_internals(seed: int, n: int, fx: float, fy: float, u0: float,
                                     v0: float) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2.0, 2.0, (n, 3))
    rotation, translation = random_pose(rng, points)
    reference = project(rotation, translation, points, Intrinsics(1.0, 1.0, 0.0, 0.0))
    pixels = project(rotation, translation, points, Intrinsics(fx, fy, u0, v0))
    triplets = choose_triplets(reference)
    # Positive scale and any offset keep the extreme points extreme: same triplets.
    other = choose_triplets(pixels)
    np.testing.assert_array_equal(other.u, triplets.u)
    np.testing.assert_array_equal(other.v, triplets.v)
    k_ref, j_ref = measured_invariants(reference, triplets)
    k, j = measured_invariants(pixels, triplets)
    np.testing.assert_allclose(k, k_ref, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(j, j_ref, rtol=1e-7, atol=1e-7)


@PROPERTY
@given(seed=seeds, n=counts, fx=focals, fy=focals, u0=offsets, v0=offsets)
def test_predicted_equals_measured(seed: int, n: int, fx: float, fy: float, u0: float,
                                   v0: float) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-2.0, 2.0, (n, 3))
    rotation, translation = random_pose(rng, points)
    pixels = project(rotation, translation, points, Intrinsics(fx, fy, u0, v0))
    triplets = choose_triplets(pixels)
    k, j = measured_invariants(pixels, triplets)
    f, g = predicted_invariants(rotation, translation, points, triplets)
    np.testing.assert_allclose(f, k, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(g, j, rtol=1e-7, atol=1e-7)


@PROPERTY
@given(seed=seeds, n=counts)
def test_triplets_are_independent(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    pixels = rng.uniform(0.0, 640.0, (n, 2))
    triplets = choose_triplets(pixels)
    for rows, axis in ((triplets.u, 0), (triplets.v, 1)):
        assert rows.shape == (n - 2, 3)
        assert np.issubdtype(rows.dtype, np.integer)
        assert (rows[:, 0] != rows[:, 1]).all() and (rows[:, 1] != rows[:, 2]).all()
        assert len({tuple(r) for r in rows.tolist()}) == n - 2
        # i, k are the extremes, so every invariant is in [0, 1].
        assert (pixels[rows[:, 0], axis] == pixels[:, axis].min()).all()
        assert (pixels[rows[:, 2], axis] == pixels[:, axis].max()).all()
    # Jacobian of (K, J) w.r.t. all 2n pixel coordinates (central differences): full rank.
    step = 1e-4
    jacobian = np.empty((2 * (n - 2), 2 * n))
    for c in range(2 * n):
        delta = np.zeros(2 * n)
        delta[c] = step
        plus = np.concatenate(measured_invariants(pixels + delta.reshape(n, 2), triplets))
        minus = np.concatenate(measured_invariants(pixels - delta.reshape(n, 2), triplets))
        jacobian[:, c] = (plus - minus) / (2.0 * step)
    assert np.linalg.matrix_rank(jacobian, tol=1e-9) == 2 * (n - 2)
    k, j = measured_invariants(pixels, triplets)
    assert ((k >= 0.0) & (k <= 1.0) & (j >= 0.0) & (j <= 1.0)).all()


def test_benchmark_scene_invariants_match() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        scene = random_scene(rng, 12)
        triplets = choose_triplets(scene.pixels)
        k, j = measured_invariants(scene.pixels, triplets)
        f, g = predicted_invariants(scene.truth.rotation, scene.truth.translation,
                                    scene.points_world, triplets)
        np.testing.assert_allclose(np.concatenate((f, g)), np.concatenate((k, j)),
                                   atol=1e-12)
        # A wrong pose predicts different invariants.
        f2, _ = predicted_invariants(scene.truth.rotation, scene.truth.translation + 0.3,
                                     scene.points_world, triplets)
        assert np.abs(f2 - k).max() > 1e-3


def test_known_values() -> None:
    pixels = np.array([[0.0, 10.0], [4.0, 0.0], [1.0, 20.0], [3.0, 15.0]])
    triplets = choose_triplets(pixels)
    np.testing.assert_array_equal(triplets.u, [[0, 2, 1], [0, 3, 1]])
    np.testing.assert_array_equal(triplets.v, [[1, 0, 2], [1, 3, 2]])
    k, j = measured_invariants(pixels, triplets)
    np.testing.assert_allclose(k, [0.25, 0.75])
    np.testing.assert_allclose(j, [0.5, 0.75])


def test_refusals() -> None:
    with pytest.raises(TooFewLandmarksError):
        choose_triplets(np.zeros((2, 2)))
    with pytest.raises(ShapeMismatchError):
        choose_triplets(np.zeros((5, 3)))
    with pytest.raises(NonFiniteInputError):
        choose_triplets(np.array([[0.0, 1.0], [np.nan, 2.0], [3.0, 4.0]]))
    with pytest.raises(DegenerateConfigurationError, match='u coordinate'):
        choose_triplets(np.array([[5.0, 1.0], [5.0, 2.0], [5.0, 4.0]]))
    pixels = np.array([[0.0, 1.0], [1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ShapeMismatchError):
        measured_invariants(pixels, Triplets(np.array([[0, 1, 5]]), np.array([[0, 1, 2]])))
    with pytest.raises(ShapeMismatchError):
        measured_invariants(pixels, Triplets(np.array([[0.0, 1.0, 2.0]]),
                                             np.array([[0, 1, 2]])))
    points = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [0.0, 1.0, -3.0]])
    with pytest.raises(PointsBehindCameraError):
        predicted_invariants(np.eye(3), np.zeros(3), points, choose_triplets(pixels))
    with pytest.raises(ShapeMismatchError):
        predicted_invariants(np.eye(3), np.zeros(2), points, choose_triplets(pixels))
