"""Structure with radial lens distortion per view (issue 17 item 3): plumb_bob k1, k2."""

from typing import List, Tuple

import numpy as np
import pytest

from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.radial import project, RadialIntrinsics, undistort_pixels
from uncal_localizer.core.structure import triangulate, View
from uncal_localizer.core.synthetic import look_at


def _scene(rng: np.random.Generator, n_views: int, n_points: int, noise: float = 0.0,
           shared: bool = False, k2: float = 0.0
           ) -> Tuple[np.ndarray, List[View], List[RadialIntrinsics]]:
    """Points in a 2 m cube seen from 2.5-4 m through barrel lenses (k1 per view)."""
    points = rng.uniform(-1.0, 1.0, (n_points, 3))
    views, lenses = [], []
    for _ in range(n_views):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        centre = direction * rng.uniform(2.5, 4.0)
        rotation = look_at(centre, rng.uniform(-0.3, 0.3, 3), roll=rng.uniform(-3.0, 3.0))
        translation = -rotation @ centre
        if shared:
            k = RadialIntrinsics(500.0, 490.0, 320.0, 240.0, -0.2, k2)
        else:
            base = rng.uniform([420, 420, 300, 220], [600, 600, 340, 260])
            k = RadialIntrinsics(*base, rng.uniform(-0.3, -0.1), k2)
        pixels = project(points, rotation, translation, k)
        pixels += noise * rng.standard_normal(pixels.shape)
        views.append(View(rotation, translation, np.arange(n_points), pixels))
        lenses.append(k)
    return points, views, lenses


def _errors(result, points) -> np.ndarray:
    return np.array([np.linalg.norm(result.positions[i] - points[i]) for i in result.positions])


@pytest.mark.parametrize('model,distortion,k2', [
    ('free', 'radial1', 0.0), ('free', 'radial2', 0.05), ('shared', 'radial1', 0.0),
    ('shared', 'radial2', 0.05)])
def test_noise_free_distorted_views_are_exact(model, distortion, k2):
    rng = np.random.default_rng(11)
    points, views, lenses = _scene(rng, 5, 12, shared=(model == 'shared'), k2=k2)
    result = triangulate(views, model=model, distortion=distortion)
    assert len(result.positions) == 12
    assert _errors(result, points).max() < 1e-8
    terms = 1 if distortion == 'radial1' else 2
    for estimate, truth, covariance in zip(result.intrinsics, lenses,
                                           result.intrinsics_covariances):
        assert isinstance(estimate, RadialIntrinsics)
        np.testing.assert_allclose([estimate.k1, estimate.k2], [truth.k1, truth.k2],
                                   atol=1e-7)
        assert covariance.shape == (4 + terms, 4 + terms)


def test_noisy_distorted_views_need_the_radial_model():
    """0.5 px noise: the pinhole fit is biased by the lenses, radial1 is not; NEES honest."""
    rng = np.random.default_rng(5)
    pinhole, radial, nees = [], [], []
    for _ in range(6):
        points, views, lenses = _scene(rng, 6, 20, noise=0.5)
        plain = triangulate(views, model='free')
        fitted = triangulate(views, model='free', distortion='radial1')
        pinhole.append(np.median(_errors(plain, points)))
        radial.append(np.median(_errors(fitted, points)))
        assert fitted.rms_px < 0.7 < plain.rms_px
        for i, position in fitted.positions.items():
            d = position - points[i]
            nees.append(d @ np.linalg.solve(fitted.covariances[i], d))
    assert np.median(radial) < 0.5 * np.median(pinhole)
    assert np.mean(nees) < 4.5


def test_a_known_lens_is_undistorted_before():
    """A calibration known per view: undistorted pixels triangulate as a pinhole scene."""
    rng = np.random.default_rng(3)
    points, views, lenses = _scene(rng, 5, 12)
    undistorted = [View(v.rotation, v.translation, v.ids, undistort_pixels(v.pixels, k))
                   for v, k in zip(views, lenses)]
    result = triangulate(undistorted, model='free')
    assert _errors(result, points).max() < 1e-8


def test_distortion_settings_are_checked():
    rng = np.random.default_rng(1)
    _, views, lenses = _scene(rng, 3, 8)
    with pytest.raises(LocalizationError, match='unknown distortion'):
        triangulate(views, distortion='fisheye')
    with pytest.raises(LocalizationError, match='calibrated'):
        triangulate(views, model='calibrated', intrinsics=lenses, distortion='radial1')
