"""Structure through an equidistant (fisheye) lens per view (issue 17 item 3): fisheye1-3."""

from typing import List, Tuple

import cv2
import numpy as np
import pytest

from uncal_localizer.core.cameras.fisheye import FisheyeIntrinsics, undistort_pixels
from uncal_localizer.core.cameras.radial import RadialIntrinsics
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.structure import (_flatten, _Layout, _linearise, _project,
                                            _start_coefficients, STRUCTURE_DISTORTIONS,
                                            triangulate, View)
from uncal_localizer.core.synthetic import look_at
from uncal_localizer.mapping import MapBuilder, MapBuilderConfig, MappingError
from uncal_localizer.nodes.structure import builder_config, STRUCTURE_PARAMETERS


def _scene(rng: np.random.Generator, n_views: int, n_points: int, noise: float = 0.0,
           shared: bool = False, terms: int = 2
           ) -> Tuple[np.ndarray, List[View], List[FisheyeIntrinsics], np.ndarray]:
    """
    Points in a 2 m cube seen from 0.9-1.3 m through fisheye lenses (cv2.fisheye).

    Returns (points, views, lenses, angles off axis in degrees of every observation): the
    lenses see the points up to 72 degrees off axis (median about 35). ``terms`` 1: k2 = 0;
    3: a k3 as well.
    """
    points = rng.uniform(-1.0, 1.0, (n_points, 3))
    views, lenses, angles = [], [], []
    common = FisheyeIntrinsics(290.0, 290.0, 424.0, 400.0, 0.02, -0.01)
    for _ in range(n_views):
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        centre = direction * rng.uniform(0.9, 1.3)
        rotation = look_at(centre, rng.uniform(-0.2, 0.2, 3), roll=rng.uniform(-3.0, 3.0))
        translation = -rotation @ centre
        k = common if shared else FisheyeIntrinsics(
            *rng.uniform([260, 260, 400, 380], [320, 320, 440, 420]),
            rng.uniform(-0.03, 0.05), rng.uniform(-0.02, 0.01))
        if terms == 1:
            k = FisheyeIntrinsics(k.fx, k.fy, k.u0, k.v0, k.k1, 0.0)
        elif terms == 3:
            k = FisheyeIntrinsics(k.fx, k.fy, k.u0, k.v0, k.k1, k.k2, -0.01)
        cam = points @ rotation.T + translation
        angle = np.degrees(np.arctan2(np.linalg.norm(cam[:, :2], axis=1), cam[:, 2]))
        seen = angle < 72.0
        matrix = np.array([[k.fx, 0.0, k.u0], [0.0, k.fy, k.v0], [0.0, 0.0, 1.0]])
        pixels, _ = cv2.fisheye.projectPoints(
            points[seen].reshape(-1, 1, 3), cv2.Rodrigues(rotation)[0],
            translation.reshape(3, 1), matrix, np.array(k.equidistant))
        pixels = pixels.reshape(-1, 2) + noise * rng.standard_normal((int(seen.sum()), 2))
        views.append(View(rotation, translation, np.flatnonzero(seen), pixels))
        lenses.append(k)
        angles.append(angle[seen])
    return points, views, lenses, np.concatenate(angles)


def _errors(result, points) -> np.ndarray:
    return np.array([np.linalg.norm(result.positions[i] - points[i]) for i in result.positions])


def _jacobians(data, layout, points, internals):
    """Return the analytic (M, 2, cols) camera and (M, 2, 3) point Jacobians of _linearise."""
    rotation, translation = data.rotation, data.translation
    cam, _ = _project(data, points, internals, rotation, translation)
    m = len(data.view)
    weight = np.ones(m)
    jc = np.zeros((m, 2, layout.size))
    jx = np.zeros((m, 2, 3))
    for row in range(m):
        for axis in range(2):
            residual = np.zeros((m, 2))
            residual[row, axis] = 1.0
            _, _, _, g_c, g_p = _linearise(data, layout, points, internals, rotation,
                                           translation, weight, cam, residual)
            jc[row, axis] = g_c
            jx[row, axis] = g_p[data.point[row]]
    return jc, jx


@pytest.mark.parametrize('lens,model,terms', [
    ('equidistant', 'free', 1), ('equidistant', 'free', 2), ('equidistant', 'shared', 2),
    ('equidistant', 'free', 3), ('equidistant', 'shared', 3),
    ('plumb_bob', 'free', 2), ('plumb_bob', 'shared', 1)])
def test_jacobians_match_central_differences(lens, model, terms):
    """Points and internals (with k1, k2), one point on a view's axis (the series branch)."""
    rng = np.random.default_rng(4)
    points, views, lenses, _ = _scene(rng, 3, 6)
    # View 0 looks straight at point 0: r = 0 there.
    centre = -views[0].rotation.T @ views[0].translation
    rotation = look_at(centre, points[0], roll=0.3)
    views[0] = View(rotation, -rotation @ centre, views[0].ids, views[0].pixels)
    data = _flatten(views)
    data.lens = lens
    layout = _Layout(model, data.n_views, None, terms)
    rows = np.array([[k.fx, k.fy, k.u0, k.v0, k.k1, k.k2, -0.02][:4 + terms] for k in lenses])
    if lens == 'plumb_bob':
        rows[:, 4:] = rng.uniform(-0.2, 0.1, (len(rows), terms))
    if model == 'shared':
        rows[:] = rows[0]
    jc, jx = _jacobians(data, layout, points, rows)
    on_axis = (data.view == 0) & (data.point == 0)
    assert on_axis.any()

    def pixels(pts, ints):
        return _project(data, pts, ints, data.rotation, data.translation)[1]

    step = 1e-6
    q = layout.q_int
    for column in range(layout.size):
        view, parameter = divmod(column, q)
        plus, minus = rows.copy(), rows.copy()
        if model == 'free':
            plus[view, parameter] += step
            minus[view, parameter] -= step
        else:
            plus[:, parameter] += step
            minus[:, parameter] -= step
        numeric = (pixels(points, plus) - pixels(points, minus)) / (2.0 * step)
        scale = 1.0 if parameter < 4 else 300.0
        np.testing.assert_allclose(jc[:, :, column], numeric, rtol=1e-6, atol=1e-6 * scale)
    for coordinate in range(3):
        numeric = np.zeros((len(data.view), 2))
        for j in range(len(points)):
            plus, minus = points.copy(), points.copy()
            plus[j, coordinate] += step
            minus[j, coordinate] -= step
            rows_j = data.point == j
            numeric[rows_j] = ((pixels(plus, rows) - pixels(minus, rows)) / (2.0 * step))[rows_j]
        np.testing.assert_allclose(jx[:, :, coordinate], numeric, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize('model,distortion', [
    ('free', 'fisheye1'), ('free', 'fisheye2'), ('shared', 'fisheye1'), ('shared', 'fisheye2'),
    ('shared', 'fisheye3')])
def test_noise_free_fisheye_views_are_exact(model, distortion):
    rng = np.random.default_rng(11)
    terms = int(distortion[-1])
    points, views, lenses, angles = _scene(rng, 5, 16, shared=(model == 'shared'),
                                           terms=terms)
    assert angles.max() > 60.0
    result = triangulate(views, model=model, distortion=distortion)
    assert len(result.positions) == len(points)
    assert _errors(result, points).max() < 1e-7
    for estimate, truth, covariance in zip(result.intrinsics, lenses,
                                           result.intrinsics_covariances):
        assert isinstance(estimate, FisheyeIntrinsics)
        assert estimate.camera_info[0] == 'equidistant'
        np.testing.assert_allclose([estimate.fx, estimate.u0, estimate.k1, estimate.k2,
                                    estimate.k3],
                                   [truth.fx, truth.u0, truth.k1, truth.k2, truth.k3], atol=1e-6)
        assert covariance.shape == (4 + terms, 4 + terms)


@pytest.mark.parametrize('model', ['free', 'shared'])
def test_wide_views_need_the_fisheye_lens(model):
    """
    0.5 px noise, points up to 72 degrees off axis: fisheye2 is at the calibrated floor.

    The floor: the true lenses undone and the true K given (model calibrated). Measured on
    these seeds (median of the per-scene medians; 95 % of the observations within 57-67
    degrees of the axis): free 2.37 mm against a floor of 1.96 mm, radial2 18.4 mm (RMS
    1.0-1.6 px), NEES 2.58; shared 2.08 mm against 1.99 mm, radial2 13.1 mm, NEES 3.55.
    Before fisheye1 / fisheye2 existed in triangulate the call was refused (unknown
    distortion).
    """
    rng = np.random.default_rng(1 if model == 'free' else 2)
    floor, fisheye, radial, nees = [], [], [], []
    for _ in range(4):
        points, views, lenses, angles = _scene(rng, 6, 30, noise=0.5,
                                               shared=(model == 'shared'))
        assert np.percentile(angles, 95) > 55.0
        calibrated = [View(v.rotation, v.translation, v.ids, undistort_pixels(v.pixels, k))
                      for v, k in zip(views, lenses)]
        known = triangulate(calibrated, model='calibrated',
                            intrinsics=[Intrinsics(k.fx, k.fy, k.u0, k.v0) for k in lenses])
        fitted = triangulate(views, model=model, distortion='fisheye2')
        plumb = triangulate(views, model=model, distortion='radial2')
        floor.append(np.median(_errors(known, points)))
        fisheye.append(np.median(_errors(fitted, points)))
        radial.append(np.median(_errors(plumb, points)))
        assert fitted.rms_px < 0.7 < plumb.rms_px
        for i, position in fitted.positions.items():
            d = position - points[i]
            nees.append(d @ np.linalg.solve(fitted.covariances[i], d))
    assert np.median(fisheye) < 1.3 * np.median(floor)
    assert np.median(radial) > 4.0 * np.median(fisheye)
    # The covariance stands behind the points (3 dof).
    assert np.mean(nees) < 4.5


def test_start_coefficients_come_from_the_lens_of_their_kind():
    fisheye = FisheyeIntrinsics(300.0, 300.0, 420.0, 400.0, 0.03, -0.01)
    radial = RadialIntrinsics(300.0, 300.0, 420.0, 400.0, -0.2, 0.05)
    np.testing.assert_allclose(_start_coefficients(fisheye, 2, 'equidistant'),
                               [[0.03, -0.01, 0.0], [0.03, -0.01, 0.0]])
    np.testing.assert_allclose(_start_coefficients([radial, fisheye], 2, 'equidistant'),
                               [[0.0, 0.0, 0.0], [0.03, -0.01, 0.0]])
    np.testing.assert_allclose(_start_coefficients([radial, fisheye], 2, 'plumb_bob'),
                               [[-0.2, 0.05], [0.0, 0.0]])


def test_a_given_fisheye_start_is_used():
    """Started from the true lens (shared), the fit converges to it from there."""
    rng = np.random.default_rng(7)
    points, views, lenses, _ = _scene(rng, 4, 16, shared=True)
    result = triangulate(views, model='shared', distortion='fisheye2', intrinsics=lenses[0])
    assert _errors(result, points).max() < 1e-7
    assert result.intrinsics[0].k2 == pytest.approx(lenses[0].k2, abs=1e-7)


def test_fisheye_settings_are_checked():
    rng = np.random.default_rng(1)
    _, views, lenses, _ = _scene(rng, 3, 10)
    assert set(STRUCTURE_DISTORTIONS) == {'none', 'radial1', 'radial2', 'fisheye1',
                                          'fisheye2', 'fisheye3'}
    with pytest.raises(LocalizationError, match='unknown distortion'):
        triangulate(views, distortion='fisheye4')
    with pytest.raises(LocalizationError, match='calibrated'):
        triangulate(views, model='calibrated', intrinsics=lenses, distortion='fisheye1')
    with pytest.raises(MappingError, match='calibrated'):
        MapBuilderConfig(model='calibrated', intrinsics=(290.0, 290.0, 424.0, 400.0),
                         distortion='fisheye2')


def _node_params(**values) -> dict:
    """Return the structure node's defaults with ``values`` (read as its parameters)."""
    params = {spec.name: spec.default for spec in STRUCTURE_PARAMETERS}
    params.update(values)
    return params


@pytest.mark.parametrize('values', [
    # The lens estimated with the internals (one lens: model shared).
    {'model': 'shared', 'distortion': 'fisheye2'},
    # The lens known: its calibration undistorts the detections as they arrive.
    {'model': 'shared', 'distortion_model': 'equidistant',
     'intrinsics': (290.0, 290.0, 424.0, 400.0),
     'distortion_coefficients': (0.02, -0.01, 0.0, 0.0)},
])
def test_the_structure_node_maps_through_a_fisheye(values):
    """The node's parameters (builder_config) through MapBuilder: the map to 1e-6 m."""
    spec = next(s for s in STRUCTURE_PARAMETERS if s.name == 'distortion')
    assert {'fisheye1', 'fisheye2'} <= set(spec.choices)
    builder = MapBuilder(builder_config(_node_params(**values)))
    rng = np.random.default_rng(3)
    points, views, _, _ = _scene(rng, 8, 16, shared=True)
    for k, view in enumerate(views):
        builder.add_view(k * 100_000_000, view.rotation, view.translation, view.ids,
                         view.pixels, None)
    builder.triangulate_ready()
    found = builder.determined()
    assert len(found) >= 12
    errors = [np.linalg.norm(e.position - points[i]) for i, e in found.items()]
    assert max(errors) < 1e-6
