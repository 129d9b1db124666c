"""Solvers against ground truth: DLT, the minimal 5-point solver, ranking, the ratio solver."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import (DegenerateConfigurationError, NonFiniteInputError,
                                         ShapeMismatchError, TooFewLandmarksError)
from uncal_localizer.core.solvers.dlt import solve_dlt
from uncal_localizer.core.solvers.minimal5 import _quartic_roots, solve_minimal5
from uncal_localizer.core.solvers.plausibility import rank_candidates
from uncal_localizer.core.solvers.ratio import solve_ratio
from uncal_localizer.core.synthetic import random_scene, Scene


def rotation_error(a: np.ndarray, b: np.ndarray) -> float:
    """Return the angle of a^T b in radians (accurate near zero, unlike arccos)."""
    return float(np.linalg.norm(Rotation.from_matrix(a.T @ b).as_rotvec()))


def pose_error(candidate: Candidate, truth: Candidate) -> tuple[float, float]:
    """Return (rotation error rad, camera position error m)."""
    return (rotation_error(candidate.rotation, truth.rotation),
            float(np.linalg.norm(candidate.camera_position - truth.camera_position)))


def is_truth(candidate: Candidate, scene: Scene, tol: float = 1e-6) -> bool:
    """Return True when the candidate is the true camera to within tol (rad, m, relative)."""
    rot, pos = pose_error(candidate, scene.truth)
    k, k_true = candidate.intrinsics.as_array(), scene.truth.intrinsics.as_array()
    return rot < tol and pos < tol and bool(np.all(np.abs(k - k_true) < tol * 1e3))


def assert_proper(candidate: Candidate, points: np.ndarray) -> None:
    """Check det R = +1, R orthonormal, positive focals, every point in front."""
    np.testing.assert_allclose(candidate.rotation @ candidate.rotation.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(candidate.rotation) > 0.0
    assert candidate.intrinsics.fx > 0.0 and candidate.intrinsics.fy > 0.0
    assert (points @ candidate.rotation[2] + candidate.translation[2] > 0.0).all()


@pytest.mark.parametrize('n', [6, 8, 30])
def test_dlt_exact_on_noise_free_scenes(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    for _ in range(30):
        scene = random_scene(rng, n)
        candidates = solve_dlt(scene.points_world, scene.pixels)
        assert len(candidates) == 1
        rot, pos = pose_error(candidates[0], scene.truth)
        assert rot < 1e-6 and pos < 1e-6
        np.testing.assert_allclose(candidates[0].intrinsics.as_array(),
                                   scene.truth.intrinsics.as_array(), rtol=1e-6)
        assert_proper(candidates[0], scene.points_world)


def test_dlt_accuracy_with_one_pixel_noise() -> None:
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(60):
        scene = random_scene(rng, 30)
        candidates = solve_dlt(scene.points_world, scene.noisy_pixels(rng, 1.0))
        assert len(candidates) == 1
        rot, pos = pose_error(candidates[0], scene.truth)
        fx_error = abs(candidates[0].intrinsics.fx / scene.truth.intrinsics.fx - 1.0)
        errors.append((rot, pos, fx_error))
    median, worst = np.median(errors, axis=0), np.max(errors, axis=0)
    # Prototype figures: median 0.009 rad / 0.02 m / 1% in fx; worst 0.035 rad / 0.11 m.
    assert median[0] < 0.02 and median[1] < 0.06 and median[2] < 0.03
    assert worst[0] < 0.1 and worst[1] < 0.4 and worst[2] < 0.15


def test_minimal5_finds_the_true_pose_in_every_scene() -> None:
    rng = np.random.default_rng(2024)
    found = 0
    for _ in range(200):
        scene = random_scene(rng, 5)
        candidates = solve_minimal5(scene.points_world, scene.pixels)
        assert 1 <= len(candidates) <= 4
        for candidate in candidates:
            assert_proper(candidate, scene.points_world)
            # Every candidate is exact: it reprojects the 5 points.
            np.testing.assert_allclose(candidate.project(scene.points_world), scene.pixels,
                                       atol=1e-6)
        assert any(is_truth(c, scene) for c in candidates)
        found += 1
    assert found == 200


def test_ranking_picks_the_true_pose() -> None:
    rng = np.random.default_rng(4202)
    first = 0
    for _ in range(300):
        scene = random_scene(rng, 5)
        ranked = rank_candidates(solve_minimal5(scene.points_world, scene.pixels),
                                 scene.image_size)
        first += is_truth(ranked[0], scene)
    print(f'rank_candidates picked the true pose in {first}/300 scenes')
    assert first >= 291   # 97%; measured 294/300 with this seed, 2961/3000 over 3 seeds.


def test_ranking_orders_by_internals() -> None:
    rotation, translation = np.eye(3), np.array([0.0, 0.0, 5.0])
    good = Candidate(rotation, translation, Intrinsics(800.0, 790.0, 322.0, 238.0))
    skewed_aspect = Candidate(rotation, translation, Intrinsics(800.0, 500.0, 320.0, 240.0))
    off_centre = Candidate(rotation, translation, Intrinsics(800.0, 800.0, 600.0, 40.0))
    ranked = rank_candidates([off_centre, skewed_aspect, good], (640, 480))
    assert ranked[0] is good
    # Without an image size the pixel centroid stands in for the image centre.
    pixels = np.array([[300.0, 200.0], [340.0, 280.0]])
    assert rank_candidates([off_centre, good], pixels=pixels)[0] is good
    assert rank_candidates([], (640, 480)) == []
    with pytest.raises(ShapeMismatchError):
        rank_candidates([good, off_centre], (0, 480))


def test_quartic_roots_match_numpy() -> None:
    rng = np.random.default_rng(3)
    cases = [rng.standard_normal(5) for _ in range(200)]
    cases += [np.poly([1.0, 1.0, -2.0, 3.0]), np.poly([0.5, -0.5, 2.0, -2.0]),
              np.array([1.0, 0.0, 0.0, 0.0, 0.0]), np.array([1e-6, 1.0, -3.0, 2.0, 0.5])]
    for coeffs in cases:
        ours = np.sort_complex(np.array(_quartic_roots(*coeffs)))
        theirs = np.sort_complex(np.roots(coeffs))
        scale = np.polyval(np.abs(coeffs), np.abs(ours)) + np.finfo(float).tiny
        residual = np.abs(np.polyval(coeffs, ours)) / scale
        assert residual.max() < 1e-9
        # Same root set (loose where roots are multiple: they are ill-conditioned).
        for root in theirs:
            assert np.abs(ours - root).min() < 1e-5 * (1.0 + abs(root))


def coplanar_scene(rng: np.random.Generator, n: int, off_plane: int = 0) -> Scene:
    """Return a scene whose first n - off_plane landmarks lie on the plane z = 1."""
    for _ in range(100):
        scene = random_scene(rng, n)
        points = scene.points_world.copy()
        points[:n - off_plane, 2] = 1.0
        depth = points @ scene.truth.rotation[2] + scene.truth.translation[2]
        if (depth > 0.5).all():
            return Scene(points, scene.truth.project(points), scene.truth, scene.image_size)
    raise AssertionError('no coplanar scene in front of the camera')


def test_refusals() -> None:
    rng = np.random.default_rng(5)
    scene = random_scene(rng, 8)
    points, pixels = scene.points_world, scene.pixels
    with pytest.raises(DegenerateConfigurationError, match='coplanar'):
        solve_dlt(*_scene_arrays(coplanar_scene(rng, 8)))
    with pytest.raises(DegenerateConfigurationError, match='coplanar'):
        solve_dlt(*_scene_arrays(coplanar_scene(rng, 8, off_plane=1)))
    with pytest.raises(DegenerateConfigurationError, match='coplanar'):
        solve_minimal5(*_scene_arrays(coplanar_scene(rng, 5)))
    line = np.outer(np.linspace(0.0, 1.0, 6), [1.0, 2.0, 0.5]) + [0.0, 0.0, 5.0]
    with pytest.raises(DegenerateConfigurationError, match='collinear'):
        solve_dlt(line, pixels[:6])
    collinear5 = points[:5].copy()
    collinear5[2] = 0.3 * collinear5[0] + 0.7 * collinear5[1]
    with pytest.raises(DegenerateConfigurationError, match='collinear'):
        solve_minimal5(collinear5, pixels[:5])
    with pytest.raises(TooFewLandmarksError):
        solve_dlt(points[:5], pixels[:5])
    with pytest.raises(TooFewLandmarksError):
        solve_minimal5(points[:4], pixels[:4])
    with pytest.raises(TooFewLandmarksError):
        solve_ratio(points[:4], pixels[:4])
    with pytest.raises(ShapeMismatchError):
        solve_minimal5(points[:6], pixels[:6])
    with pytest.raises(ShapeMismatchError):
        solve_dlt(points, pixels[:7])
    with pytest.raises(ShapeMismatchError):
        solve_dlt(points[:, :2], pixels)
    with pytest.raises(ShapeMismatchError):
        solve_minimal5(points[:5], pixels[:5].T)
    for solver in (solve_dlt, solve_minimal5, solve_ratio):
        bad = points[:5 if solver is solve_minimal5 else 8].copy()
        bad[1, 2] = np.nan
        with pytest.raises(NonFiniteInputError):
            solver(bad, pixels[:len(bad)])
        bad_pixels = pixels[:len(bad)].copy()
        bad_pixels[0, 0] = np.inf
        with pytest.raises(NonFiniteInputError):
            solver(points[:len(bad)], bad_pixels)


def test_minimal5_four_coplanar_is_not_degenerate() -> None:
    # 4 coplanar + 1 off-plane: the homography (8) + 2 equations + zero skew = 11 = 10
    # unknowns + scale, so the pose is still determined; only all 5 coplanar is refused.
    rng = np.random.default_rng(21)
    for _ in range(30):
        scene = coplanar_scene(rng, 5, off_plane=1)
        candidates = solve_minimal5(scene.points_world, scene.pixels)
        assert any(is_truth(c, scene) for c in candidates)


def _scene_arrays(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Return (points_world, pixels) of a scene."""
    return scene.points_world, scene.pixels


def test_solvers_return_nothing_for_impossible_pixels() -> None:
    # Points behind the camera for every solution: mirror the pixels of a real scene.
    rng = np.random.default_rng(9)
    scene = random_scene(rng, 8)
    mirrored = scene.pixels * [-1.0, 1.0]
    assert solve_dlt(scene.points_world, mirrored) == []


def test_ratio_solver_recovers_noise_free_poses() -> None:
    rng = np.random.default_rng(8)
    for _ in range(12):
        scene = random_scene(rng, 8)
        wobble = Rotation.from_rotvec(rng.normal(0.0, 0.05, 3)).as_matrix()
        initial = Candidate(wobble @ scene.truth.rotation,
                            scene.truth.translation + rng.normal(0.0, 0.2, 3),
                            Intrinsics(600.0, 600.0, 320.0, 240.0))
        for start in (initial, None):
            candidates = solve_ratio(scene.points_world, scene.pixels, initial=start)
            assert len(candidates) == 1
            assert is_truth(candidates[0], scene, tol=1e-7)
            assert_proper(candidates[0], scene.points_world)


def test_ratio_solver_with_noise_and_five_points() -> None:
    rng = np.random.default_rng(12)
    errors = []
    for _ in range(10):
        scene = random_scene(rng, 30)
        candidates = solve_ratio(scene.points_world, scene.noisy_pixels(rng, 1.0))
        assert len(candidates) == 1
        errors.append(pose_error(candidates[0], scene.truth))
    assert np.median(errors, axis=0)[0] < 0.03
    # n = 5: from the image-size-ranked minimal solution the fit is exact.
    hits = 0
    for _ in range(10):
        scene = random_scene(rng, 5)
        candidates = solve_ratio(scene.points_world, scene.pixels,
                                 image_size=scene.image_size)
        hits += len(candidates) == 1 and is_truth(candidates[0], scene)
    assert hits >= 9
    # A start with landmarks behind the camera gives nothing rather than garbage.
    behind = Candidate(scene.truth.rotation, -scene.truth.translation, scene.truth.intrinsics)
    assert solve_ratio(scene.points_world, scene.pixels, initial=behind) == []
