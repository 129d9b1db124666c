"""Structure from known poses with unknown internals (Sec. 2.2, 2.3, appendix)."""

from typing import List, Tuple

import numpy as np
import pytest

from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import DegenerateConfigurationError
from uncal_localizer.core.structure import (InsufficientConstraintsError, interpolate_pose,
                                            Observations, triangulate, TwoViewAmbiguityError,
                                            View)
from uncal_localizer.core.synthetic import look_at


def _scene(rng: np.random.Generator, n_views: int, n_points: int, noise: float = 0.0,
           shared: bool = False) -> Tuple[np.ndarray, List[View], List[Intrinsics]]:
    """Points in a 2 m cube, cameras 4-6 m away looking at it, internals per view."""
    points = rng.uniform(-1.0, 1.0, (n_points, 3))
    views, internals = [], []
    common = Intrinsics(800.0, 780.0, 320.0, 240.0)
    for _ in range(n_views):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        centre = direction * rng.uniform(4.0, 6.0)
        rotation = look_at(centre, rng.uniform(-0.3, 0.3, 3), roll=rng.uniform(-3.0, 3.0))
        translation = -rotation @ centre
        k = common if shared else Intrinsics(*rng.uniform([650, 650, 290, 210],
                                                          [950, 950, 350, 270]))
        cam = points @ rotation.T + translation
        pixels = np.column_stack((k.fx * cam[:, 0] / cam[:, 2] + k.u0,
                                  k.fy * cam[:, 1] / cam[:, 2] + k.v0))
        pixels += noise * rng.standard_normal(pixels.shape)
        views.append(View(rotation, translation, np.arange(n_points), pixels))
        internals.append(k)
    return points, views, internals


def _max_error(result, points) -> float:
    return max(float(np.linalg.norm(result.positions[i] - points[i])) for i in result.positions)


@pytest.mark.parametrize('model,n_views,n_points', [
    ('free', 3, 4), ('free', 5, 3), ('free', 8, 30), ('shared', 2, 4), ('shared', 4, 10),
    ('calibrated', 2, 5), ('calibrated', 4, 10)])
def test_noise_free_is_exact(model, n_views, n_points):
    rng = np.random.default_rng(100 + n_views * 10 + n_points)
    points, views, internals = _scene(rng, n_views, n_points, shared=(model != 'free'))
    result = triangulate(views, model=model,
                         intrinsics=internals if model == 'calibrated' else None)
    assert len(result.positions) == n_points and not result.undetermined
    assert _max_error(result, points) < 1e-8
    assert result.rms_px < 1e-8
    if model != 'calibrated':
        for est, true in zip(result.intrinsics, internals):
            assert np.allclose(est.as_array(), true.as_array(), atol=1e-6)


@pytest.mark.parametrize('model', ['free', 'shared', 'calibrated'])
def test_noisy_accuracy_and_nees(model):
    """1 px noise: errors near the predicted covariance; mean NEES in a chi-square band."""
    rng = np.random.default_rng(7)
    nees, errors = [], []
    trials = 30
    for _ in range(trials):
        points, views, internals = _scene(rng, 5, 8, noise=1.0, shared=(model != 'free'))
        views = [View(v.rotation, v.translation, v.ids, v.pixels, np.ones(len(v.ids)))
                 for v in views]
        result = triangulate(views, model=model,
                             intrinsics=internals if model == 'calibrated' else None)
        for i, position in result.positions.items():
            e = position - points[i]
            errors.append(np.linalg.norm(e))
            nees.append(float(e @ np.linalg.solve(result.covariances[i], e)))
    nees = np.asarray(nees)
    # 240 chi-square(3) samples: mean 3, std of the mean ~0.16 (more: points of one trial
    # share the internals' errors). Band 2.3-4.0; the median must sit near 2.37.
    assert 2.3 < nees.mean() < 4.0, nees.mean()
    assert 1.8 < np.median(nees) < 3.0
    # Sensible accuracy: 1 px at f ~ 800 and 5 m is ~6 mm laterally; depth is worse.
    assert np.median(errors) < {'free': 0.06, 'shared': 0.015, 'calibrated': 0.015}[model]


def test_two_views_free_refused_with_reason():
    rng = np.random.default_rng(1)
    _, views, _ = _scene(rng, 2, 20)
    with pytest.raises(TwoViewAmbiguityError) as info:
        triangulate(views, model='free')
    message = str(info.value)
    assert 'N n >= 2 (N + n)' in message and "model='shared'" in message
    assert "model='calibrated'" in message
    assert isinstance(info.value, ValueError)


def test_insufficient_count_refused():
    """N = 3, n = 3 free: 2 N (n - 2) = 6 < 3 n = 9."""
    rng = np.random.default_rng(2)
    _, views, _ = _scene(rng, 3, 3)
    with pytest.raises(InsufficientConstraintsError):
        triangulate(views, model='free')


def test_points_in_too_few_views_are_undetermined():
    rng = np.random.default_rng(3)
    points, views, _ = _scene(rng, 4, 12)
    # Point 0 only in views 0, 1; point 1 only in view 2.
    trimmed = []
    for k, view in enumerate(views):
        keep = np.ones(12, dtype=bool)
        keep[0] = k in (0, 1)
        keep[1] = k == 2
        trimmed.append(View(view.rotation, view.translation, view.ids[keep],
                            view.pixels[keep]))
    result = triangulate(trimmed, model='free')
    assert set(result.undetermined) == {0, 1}
    assert 'seen in 2 view(s); free internals need 3 (appendix)' in result.undetermined[0]
    assert 'seen in 1 view(s)' in result.undetermined[1]
    assert _max_error(result, points) < 1e-8
    # With min_views=2 the 2-view point is fixed by the internals the others determine.
    relaxed = triangulate(trimmed, model='free', min_views=2)
    assert 0 in relaxed.positions and set(relaxed.undetermined) == {1}
    assert np.linalg.norm(relaxed.positions[0] - points[0]) < 1e-8


def test_outlier_observations_flagged():
    rng = np.random.default_rng(4)
    points, views, _ = _scene(rng, 6, 20, noise=0.5)
    pixels = views[2].pixels.copy()
    pixels[3] += (30.0, -20.0)
    pixels[7] += (0.0, 15.0)
    views[2] = View(views[2].rotation, views[2].translation, views[2].ids, pixels)
    result = triangulate(views, model='free')
    assert np.flatnonzero(~result.inliers[2]).tolist() == [3, 7]
    assert all(result.inliers[k].all() for k in range(6) if k != 2)
    assert _max_error(result, points) < 0.05


def _interpolation_case(seed, n_views, n_points, shared):
    rng = np.random.default_rng(seed)
    points, views, internals = _scene(rng, n_views, n_points, shared=shared)
    unknown = views[-1]
    truth = Candidate(unknown.rotation, unknown.translation, internals[-1])
    return points, views[:-1], Observations(unknown.ids, unknown.pixels), truth


@pytest.mark.parametrize('model,n_views,n_points', [
    ('free', 4, 5), ('shared', 5, 4), ('shared', 8, 3), ('free', 6, 8)])
@pytest.mark.parametrize('eliminate', [False, True])
def test_interpolation_noise_free_exact(model, n_views, n_points, eliminate):
    points, known, unknown, truth = _interpolation_case(
        30 + n_views, n_views, n_points, shared=(model == 'shared'))
    result = interpolate_pose(known, unknown, model=model, eliminate_structure=eliminate)
    found = [result] + list(result.alternatives)
    best = min(np.linalg.norm(r.camera_position - truth.camera_position) for r in found)
    assert best < 1e-7
    # A prior near the truth picks the right root of a minimal case.
    chosen = interpolate_pose(known, unknown, model=model, eliminate_structure=eliminate,
                              prior=truth)
    assert np.linalg.norm(chosen.camera_position - truth.camera_position) < 1e-7
    assert np.allclose(chosen.rotation, truth.rotation, atol=1e-7)
    assert max(np.linalg.norm(chosen.structure.positions[i] - points[i])
               for i in chosen.structure.positions) < 1e-7


@pytest.mark.parametrize('model,n_views,n_points,error', [
    ('free', 4, 4, InsufficientConstraintsError),   # 2 N (n - 2) = 16 < 3 n + 6 = 18
    ('free', 5, 4, InsufficientConstraintsError),   # count holds; the station needs n >= 5
    ('free', 3, 8, TwoViewAmbiguityError)])         # 2 known stations (appendix)
def test_interpolation_refused(model, n_views, n_points, error):
    _, known, unknown, _ = _interpolation_case(50, n_views, n_points, model == 'shared')
    with pytest.raises(error):
        interpolate_pose(known, unknown, model=model)


def _flat_case(seed: int, thickness: float, shared: bool):
    """Return 5 known stations and a sixth before a 2 m square of 16 points ``thickness`` deep."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (16, 3)) * [1.0, 1.0, thickness]
    views = []
    for index in range(6):
        direction = rng.standard_normal(3)
        direction[2] = abs(direction[2]) + 1.0
        centre = direction / np.linalg.norm(direction) * rng.uniform(4.0, 6.0)
        rotation = look_at(centre, rng.uniform(-0.3, 0.3, 3), roll=rng.uniform(-3.0, 3.0))
        translation = -rotation @ centre
        k = Intrinsics(800.0, 780.0, 320.0, 240.0) if shared else Intrinsics(
            *rng.uniform([650, 650, 290, 210], [950, 950, 350, 270]))
        cam = points @ rotation.T + translation
        pixels = np.column_stack((k.fx * cam[:, 0] / cam[:, 2] + k.u0,
                                  k.fy * cam[:, 1] / cam[:, 2] + k.v0))
        views.append(View(rotation, translation, np.arange(16),
                          pixels + 0.5 * rng.standard_normal(pixels.shape)))
    last = views[-1]
    return views[:-1], Observations(last.ids, last.pixels), -last.rotation.T @ last.translation


def test_free_internals_of_a_station_before_a_plane_are_refused():
    """
    A station of free internals seeing a (nearly) flat layout is refused, not overconfident.

    One view of a plane leaves two of its internals undetermined: 5 mm deep on 2 m the old
    code fitted them from the depth noise and gave a camera centre 0.3-1.5 m off with a
    covariance it understated (MIN_FREE_THICKNESS). The refusal names the way out: one
    camera for every station (model shared) is determined there, and a layout 0.4 m deep
    is not refused (its covariance covers its error).
    """
    for seed in range(3):
        known, unknown, _ = _flat_case(seed, 0.005, shared=False)
        with pytest.raises(DegenerateConfigurationError, match="nearly on one plane.*'shared'"):
            interpolate_pose(known, unknown, model='free')
        known, unknown, centre = _flat_case(seed, 0.005, shared=True)
        found = interpolate_pose(known, unknown, model='shared')
        assert np.linalg.norm(found.camera_position - centre) < 0.05
        known, unknown, centre = _flat_case(seed, 0.4, shared=False)
        found = interpolate_pose(known, unknown, model='free')
        error = found.camera_position - centre
        assert error @ np.linalg.solve(found.covariance[:3, :3], error) < 16.3  # chi2_3 0.999
