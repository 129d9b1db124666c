"""``interpolate_pose`` through the lens models of ``triangulate`` (issue 17 item 3, Sec. 2.3)."""

from typing import Callable

import numpy as np
import pytest
from test_structure_distortion import _scene as radial_scene
from test_structure_fisheye import _scene as fisheye_scene

from uncal_localizer.core.cameras.fisheye import FisheyeIntrinsics
from uncal_localizer.core.cameras.radial import RadialIntrinsics, undistort_pixels
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.structure import (InsufficientConstraintsError, interpolate_pose,
                                            Observations, View)


def _radial(rng, n_views, n_points, noise=0.0, shared=False, terms=1):
    """Barrel lenses (plumb_bob k1, and k2 = 0.05 with terms 2), fy within 2 % of fx."""
    return radial_scene(rng, n_views, n_points, noise=noise, shared=shared,
                        k2=0.05 if terms == 2 else 0.0, aspect=0.02)[:3]


def _fisheye(rng, n_views, n_points, noise=0.0, shared=False, terms=2):
    """Equidistant lenses seeing the points up to 72 degrees off axis (cv2.fisheye)."""
    return fisheye_scene(rng, n_views, n_points, noise=noise, shared=shared, terms=terms)[:3]


SCENES = {'radial1': (_radial, 1), 'radial2': (_radial, 2), 'fisheye1': (_fisheye, 1),
          'fisheye2': (_fisheye, 2), 'fisheye3': (_fisheye, 3)}


def _case(scene: Callable, seed: int, model: str, terms: int, noise: float = 0.0,
          n_views: int = 6, n_points: int = 16):
    """Return (points, known views, the last view as unknown, its centre, every lens)."""
    rng = np.random.default_rng(seed)
    points, views, lenses = scene(rng, n_views, n_points, noise=noise,
                                  shared=(model == 'shared'), terms=terms)
    last = views[-1]
    centre = -last.rotation.T @ last.translation
    return points, views, Observations(last.ids, last.pixels), centre, lenses


def _coefficients(k) -> np.ndarray:
    if isinstance(k, FisheyeIntrinsics):
        return np.array([k.k1, k.k2, k.k3])
    return np.array([k.k1, k.k2, 0.0])


@pytest.mark.parametrize('model,distortion', [
    ('free', 'radial1'), ('free', 'radial2'), ('shared', 'radial2'), ('free', 'fisheye2'),
    ('shared', 'fisheye1'), ('shared', 'fisheye3')])
@pytest.mark.parametrize('eliminate', [False, True])
def test_noise_free_distorted_station_is_exact(model, distortion, eliminate):
    """Every station's lens recovered with the unknown pose, on both solver paths."""
    scene, terms = SCENES[distortion]
    points, views, unknown, centre, lenses = _case(scene, 7, model, terms)
    result = interpolate_pose(views[:-1], unknown, model=model, distortion=distortion,
                              eliminate_structure=eliminate)
    assert np.linalg.norm(result.camera_position - centre) < 1e-7
    assert np.allclose(result.rotation, views[-1].rotation, atol=1e-7)
    assert result.distortion == distortion
    lens = FisheyeIntrinsics if distortion.startswith('fisheye') else RadialIntrinsics
    assert isinstance(result.intrinsics, lens)
    np.testing.assert_allclose(_coefficients(result.intrinsics), _coefficients(lenses[-1]),
                               atol=1e-7)
    np.testing.assert_allclose(result.intrinsics.as_array(), lenses[-1].as_array(), rtol=1e-8)
    # The structure carries every station's lens (the unknown one last) and its covariance.
    assert len(result.structure.intrinsics) == len(views)
    for estimate, truth, covariance in zip(result.structure.intrinsics, lenses,
                                           result.structure.intrinsics_covariances):
        np.testing.assert_allclose(_coefficients(estimate), _coefficients(truth), atol=1e-7)
        assert covariance.shape == (4 + terms, 4 + terms)
    assert max(np.linalg.norm(result.structure.positions[i] - points[i])
               for i in result.structure.positions) < 1e-7


@pytest.mark.parametrize('model,distortion', [
    ('free', 'radial1'), ('shared', 'radial2'), ('free', 'fisheye2'), ('shared', 'fisheye2')])
def test_the_lens_model_recovers_the_undistorted_fit(model, distortion):
    """
    0.5 px noise, 12 scenes: the pinhole fit of the distorted pixels is off, the lens not.

    'Undistorted' is the pinhole fit of the same noisy pixels undistorted with the true
    lenses (the floor). Measured (median camera-centre error in m, none / lens /
    undistorted): free radial1 0.057 / 0.024 / 0.024, shared radial2 0.027 / 0.0073 /
    0.0077, free fisheye2 0.134 / 0.0057 / 0.0066, shared fisheye2 0.081 / 0.0028 / 0.0037.
    """
    scene, terms = SCENES[distortion]
    errors = {'none': [], 'lens': [], 'undistorted': []}
    for seed in range(100, 112):
        _, views, unknown, centre, lenses = _case(scene, seed, model, terms, noise=0.5)
        flat = [View(v.rotation, v.translation, v.ids, undistort_pixels(v.pixels, k))
                for v, k in zip(views, lenses)]
        runs = (('none', views, 'none'), ('lens', views, distortion),
                ('undistorted', flat, 'none'))
        for name, chosen, lens in runs:
            found = interpolate_pose(chosen[:-1], Observations(chosen[-1].ids, chosen[-1].pixels),
                                     model=model, distortion=lens)
            errors[name].append(np.linalg.norm(found.camera_position - centre))
    median = {name: float(np.median(e)) for name, e in errors.items()}
    assert median['lens'] < 1.5 * median['undistorted']
    assert median['none'] > 2.0 * median['lens']


@pytest.mark.parametrize('model,distortion,eliminate', [
    ('free', 'radial1', False), ('shared', 'fisheye2', False), ('free', 'fisheye2', True)])
def test_the_pose_covariance_does_not_understate_the_error(model, distortion, eliminate):
    """
    NEES of the camera centre (3 dof, expectation 3) over seeded noisy scenes.

    Measured mean / median: free radial1 2.39 / 2.12 (24 scenes), shared fisheye2
    2.47 / 2.10 (24), free fisheye2 by variable projection 3.99 / 2.02 (16); over 40 other
    seeds (200-239) free fisheye2 4.1 (the pinhole fit of the same pixels undistorted with
    the true lenses: 5.1).
    """
    scene, terms = SCENES[distortion]
    nees = []
    for seed in range(300, 316 if eliminate else 324):
        _, views, unknown, centre, _ = _case(scene, seed, model, terms, noise=0.5)
        found = interpolate_pose(views[:-1], unknown, model=model, distortion=distortion,
                                 eliminate_structure=eliminate)
        error = found.camera_position - centre
        nees.append(error @ np.linalg.solve(found.covariance[:3, :3], error))
    assert np.mean(nees) < 5.0
    assert np.median(nees) < 4.0


def test_unknown_and_calibrated_distortion_are_refused():
    _, views, unknown, _, lenses = _case(_radial, 3, 'free', 1)
    with pytest.raises(LocalizationError, match='unknown distortion'):
        interpolate_pose(views[:-1], unknown, distortion='radial3')
    with pytest.raises(LocalizationError, match='calibrated'):
        interpolate_pose(views[:-1], unknown, model='calibrated',
                         intrinsics=[Intrinsics(*k.as_array()) for k in lenses],
                         distortion='radial1')


def test_the_counts_include_the_lens_coefficients():
    """
    Free internals: 2 N (n - 2) >= 3 n + 6 gains t per station; the station needs (10 + t) / 2.

    N = 4, n = 5: 40 pixel coordinates for 37 pinhole unknowns, 45 with radial2. The station
    seeing 5 of 12 points suffices for a pinhole, not for its own k1 (11 unknowns).
    """
    _, views, unknown, _, lenses = _case(_radial, 4, 'free', 2, n_views=4, n_points=5)
    flat = [View(v.rotation, v.translation, v.ids, undistort_pixels(v.pixels, k))
            for v, k in zip(views, lenses)]
    interpolate_pose(flat[:-1], Observations(flat[-1].ids, flat[-1].pixels), model='free')
    with pytest.raises(InsufficientConstraintsError, match='45 unknowns'):
        interpolate_pose(views[:-1], unknown, model='free', distortion='radial2')
    _, views, unknown, _, _ = _case(_radial, 5, 'free', 1, n_views=6, n_points=12)
    with pytest.raises(InsufficientConstraintsError, match='needs 6'):
        interpolate_pose(views[:-1], Observations(unknown.ids[:5], unknown.pixels[:5]),
                         model='free', distortion='radial1')
    six = interpolate_pose(views[:-1], Observations(unknown.ids[:6], unknown.pixels[:6]),
                           model='free', distortion='radial1')
    assert six.rms_px < 1e-6


@pytest.mark.parametrize('distortion', ['none', 'radial1'])
def test_undetermined_points_with_any_ids(distortion):
    """
    A point the known stations cannot fix is reported by its id, whatever the ids are.

    triangulate names the undetermined points by id and the joint fit's assembly took them
    as indices: ids beyond the point count (tag corners 10 T + 1..4) raised IndexError.
    """
    _, views, unknown, centre, _ = _case(_radial, 8, 'free', 1, n_views=6, n_points=12)
    ids = 1000 + 10 * np.arange(12)
    # Point 0 in two known stations only: undetermined with free internals (3 views).
    renamed = [View(v.rotation, v.translation, ids[v.ids], v.pixels) if k < 2 else
               View(v.rotation, v.translation, ids[v.ids[1:]], v.pixels[1:])
               for k, v in enumerate(views[:-1])]
    lens = {} if distortion == 'none' else {'distortion': distortion}  # 'none': main's call
    found = interpolate_pose(renamed, Observations(ids[unknown.ids], unknown.pixels),
                             model='free', **lens)
    assert set(found.structure.undetermined) == {1000}
    assert set(found.structure.positions) == set(ids[1:].tolist())
    if distortion != 'none':
        assert np.linalg.norm(found.camera_position - centre) < 1e-7
