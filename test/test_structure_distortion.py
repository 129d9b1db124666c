"""Structure with radial lens distortion per view (issue 17 item 3): plumb_bob k1, k2."""

from dataclasses import replace
from typing import List, Tuple

import numpy as np
import pytest

from uncal_localizer.core.cameras.radial import project, RadialIntrinsics, undistort_pixels
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.structure import triangulate, View
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.mapping import MapBuilder, MapBuilderConfig, MappingError
from uncal_localizer.simulation.scenarios import build


def _scene(rng: np.random.Generator, n_views: int, n_points: int, noise: float = 0.0,
           shared: bool = False, k2: float = 0.0, aspect: float = 0.0
           ) -> Tuple[np.ndarray, List[View], List[RadialIntrinsics]]:
    """
    Points in a 2 m cube seen from 2.5-4 m through barrel lenses (k1 per view).

    ``aspect`` > 0: fy within fx (1 +- aspect) (the same draws), as real pixels are nearly
    square; 0: fx and fy drawn apart in 420-600 px.
    """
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
            if aspect:
                base[1] = base[0] * (1.0 + aspect * ((base[1] - 420.0) / 90.0 - 1.0))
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


def _mapped(name: str, **settings) -> np.ndarray:
    """Return the landmark errors of the map builder on 8 s of a scenario at 10 Hz."""
    sc = replace(build(name, 8.0), rate_hz=10.0)
    builder = MapBuilder(MapBuilderConfig(**{'max_views_per_landmark': 15,
                                             'max_views_per_call': 30, **settings}))
    for frame in sc.frames(0):
        builder.add_view(frame.stamp_ns, frame.truth.rotation, frame.truth.translation,
                         frame.ids, frame.pixels, np.full(len(frame.ids), sc.sigma_px))
    builder.triangulate_ready()
    builder.triangulate_ready()
    truth = dict(zip(sc.landmark_map.ids.tolist(), sc.landmark_map.positions))
    return np.array([np.linalg.norm(e.position - truth[i])
                     for i, e in builder.determined().items()])


def test_map_builder_estimates_or_undoes_the_lens():
    """The structure node's builder: a pinhole map through these lenses is metres off."""
    lens = build('distorted_fixed').internals_at(0.0)
    known = _mapped('distorted_fixed', model='free',
                    intrinsics=(lens.fx, lens.fy, lens.u0, lens.v0),
                    distortion_coefficients=(lens.k1, lens.k2, 0.0, 0.0, 0.0))
    shared = _mapped('distorted_fixed', model='shared', distortion='radial2')
    zoom = _mapped('distorted_zoom', model='free', distortion='radial1')
    pinhole = _mapped('distorted_zoom', model='free')
    for errors in (known, shared, zoom):
        assert len(errors) >= 40
        assert np.median(errors) < 0.1
    assert np.median(pinhole) > 10 * np.median(zoom)


@pytest.mark.parametrize('settings,message', [
    ({'distortion': 'radial3'}, 'distortion'),
    ({'model': 'calibrated', 'intrinsics': (500.0, 500.0, 320.0, 240.0),
      'distortion': 'radial1'}, 'calibrated'),
    ({'distortion_coefficients': (-0.2, 0.0, 0.0, 0.0, 0.0)}, 'intrinsics'),
])
def test_map_builder_refuses_inconsistent_lens_settings(settings, message):
    with pytest.raises(MappingError, match=message):
        MapBuilderConfig(**settings)
