"""Every refusal of solve_pose: the right exception, and a message that says what to do."""

import numpy as np
import pytest

from uncal_localizer import (DegenerateConfigurationError, DuplicateIdError,
                             ImplausibleIntrinsicsError, LocalizationError, NonFiniteInputError,
                             PointsBehindCameraError, ShapeMismatchError, solve_pose,
                             TooFewLandmarksError)
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.synthetic import random_scene, SceneConfig
from uncal_localizer.core.validation import check_intrinsics

SIZE = (640, 480)


@pytest.fixture
def scene():
    return random_scene(np.random.default_rng(40), 12)


def test_shapes(scene):
    with pytest.raises(ShapeMismatchError, match='one pixel per landmark'):
        solve_pose(scene.points_world, scene.pixels[:-1])
    with pytest.raises(ShapeMismatchError, match=r'\(n, 3\)'):
        solve_pose(scene.points_world[:, :2], scene.pixels)
    with pytest.raises(ShapeMismatchError, match=r'\(n, 2\)'):
        solve_pose(scene.points_world, scene.pixels.ravel())
    with pytest.raises(ShapeMismatchError, match='sigmas'):
        solve_pose(scene.points_world, scene.pixels, sigmas=np.ones(3))


def test_non_finite(scene):
    pixels = scene.pixels.copy()
    pixels[3, 1] = np.nan
    with pytest.raises(NonFiniteInputError, match=r'rows \[3\].*drop'):
        solve_pose(scene.points_world, pixels)
    points = scene.points_world.copy()
    points[0, 0] = np.inf
    with pytest.raises(NonFiniteInputError):
        solve_pose(points, scene.pixels)


def test_duplicate_ids(scene):
    ids = list(range(12))
    ids[5] = 2
    with pytest.raises(DuplicateIdError, match=r"\['2'\].*one observation"):
        solve_pose(scene.points_world, scene.pixels, ids=ids)


@pytest.mark.parametrize('model,n', [('free', 4), ('square', 5), ('focal', 3),
                                     ('calibrated', 3)])
def test_too_few_landmarks_names_the_number(scene, model, n):
    with pytest.raises(TooFewLandmarksError, match='at least'):
        solve_pose(scene.points_world[:n], scene.pixels[:n], model=model, image_size=SIZE,
                   intrinsics=scene.truth.intrinsics)


def test_coplanar_names_the_models_that_work():
    plane = random_scene(np.random.default_rng(41), 12,
                         SceneConfig(box_min=(-2, -2, 0), box_max=(2, 2, 0)))
    for model in ('free', 'square'):
        with pytest.raises(DegenerateConfigurationError, match="'focal'.*'calibrated'"):
            solve_pose(plane.points_world, plane.pixels, model=model)
    est = solve_pose(plane.points_world, plane.pixels, model='focal', image_size=SIZE)
    assert est.model == 'focal'


def test_collinear_never_works():
    t = np.linspace(0.0, 1.0, 8)[:, None]
    points = np.hstack((t, 2 * t, 3 * t + 5.0))
    pixels = np.column_stack((300 + 10 * t[:, 0], 200 + 5 * t[:, 0]))
    for model in ('free', 'calibrated'):
        with pytest.raises(DegenerateConfigurationError, match='collinear'):
            solve_pose(points, pixels, model=model, intrinsics=Intrinsics(800, 800, 320, 240))


def test_prior_behind_camera(scene):
    turn = np.diag([-1.0, 1.0, -1.0])
    prior = Candidate(turn @ scene.truth.rotation, turn @ scene.truth.translation,
                      scene.truth.intrinsics)
    with pytest.raises(PointsBehindCameraError, match='behind the camera'):
        solve_pose(scene.points_world, scene.pixels, prior=prior)


@pytest.mark.parametrize('k,match', [
    (Intrinsics(-800.0, 780.0, 320.0, 240.0), 'not positive'),
    (Intrinsics(1e5, 1e5, 320.0, 240.0), 'exceeds'),
    (Intrinsics(800.0, 500.0, 320.0, 240.0), 'fx / fy'),
    (Intrinsics(800.0, 800.0, 3000.0, 240.0), 'principal point'),
    (Intrinsics(np.nan, 800.0, 320.0, 240.0), 'not finite'),
])
def test_implausible_intrinsics(scene, k, match):
    with pytest.raises(ImplausibleIntrinsicsError, match=match):
        check_intrinsics(k, SIZE)
    with pytest.raises(ImplausibleIntrinsicsError, match=match):
        solve_pose(scene.points_world, scene.pixels, model='calibrated', intrinsics=k,
                   image_size=SIZE)


def test_missing_internals_and_bad_options(scene):
    with pytest.raises(ImplausibleIntrinsicsError, match='intrinsics='):
        solve_pose(scene.points_world, scene.pixels, model='calibrated')
    with pytest.raises(ImplausibleIntrinsicsError, match='principal_point'):
        solve_pose(scene.points_world, scene.pixels, model='focal')
    with pytest.raises(LocalizationError, match='unknown intrinsics model'):
        solve_pose(scene.points_world, scene.pixels, model='fisheye')
    with pytest.raises(LocalizationError, match='unknown method'):
        solve_pose(scene.points_world, scene.pixels, method='magic')
    with pytest.raises(LocalizationError, match="model='free'"):
        solve_pose(scene.points_world, scene.pixels, method='ratio', model='focal',
                   image_size=SIZE)
    assert issubclass(LocalizationError, ValueError)
