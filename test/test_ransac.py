"""LO-MSAC cold start: mis-identified landmarks are flagged, the pose stays accurate."""

import numpy as np
import pytest

from uncal_localizer.core.bounds import cramer_rao_bound
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.errors import ConvergenceError
from uncal_localizer.core.ransac import ransac
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SQUARE = SceneConfig(intrinsics=Intrinsics(800.0, 800.0, 330.0, 250.0))


def _swap_ids(rng, pixels, share):
    n = len(pixels)
    wrong = rng.choice(n, int(round(share * n)), replace=False)
    out = pixels.copy()
    out[wrong] = pixels[np.roll(wrong, 1)]
    truth = np.ones(n, dtype=bool)
    truth[wrong] = False
    return out, truth


@pytest.mark.parametrize('name', ['free', 'calibrated', 'focal'])
def test_thirty_percent_wrong_ids(name):
    rng = np.random.default_rng(20)
    for trial in range(8):
        scene = random_scene(rng, 30, SQUARE)
        pixels, truth = _swap_ids(rng, scene.noisy_pixels(rng, 1.0), 0.3)
        k = scene.truth.intrinsics
        model = make_camera_model(name, intrinsics=k, principal_point=(k.u0, k.v0))
        result = ransac(scene.points_world, pixels, model, rng=trial, image_size=(640, 480))
        moved = np.linalg.norm(pixels - scene.pixels, axis=1) > 15.0
        assert not np.any(result.inliers & moved), 'a grossly wrong id was kept'
        assert np.count_nonzero(result.inliers & truth) >= 0.85 * truth.sum()
        bound = cramer_rao_bound(scene.truth, scene.points_world[truth], 1.0)
        error = np.linalg.norm(result.candidate.camera_position - scene.truth.camera_position)
        assert error < 10.0 * bound.position_rms


def test_seeded_and_reproducible():
    rng = np.random.default_rng(21)
    scene = random_scene(rng, 25)
    pixels, _ = _swap_ids(rng, scene.noisy_pixels(rng, 1.0), 0.3)
    model = make_camera_model('free')
    a = ransac(scene.points_world, pixels, model, rng=5)
    b = ransac(scene.points_world, pixels, model, rng=5)
    assert np.array_equal(a.inliers, b.inliers) and a.samples == b.samples
    assert np.allclose(a.candidate.translation, b.candidate.translation)


def test_adaptive_stopping_is_quick_without_outliers():
    rng = np.random.default_rng(22)
    scene = random_scene(rng, 30)
    result = ransac(scene.points_world, scene.noisy_pixels(rng, 0.5), make_camera_model('free'),
                    rng=0)
    assert result.samples <= 24 and result.inliers.all()


def test_pure_noise_raises():
    rng = np.random.default_rng(23)
    scene = random_scene(rng, 12)
    garbage = rng.uniform(0, 640, (12, 2))
    with pytest.raises(ConvergenceError):
        ransac(scene.points_world, garbage, make_camera_model('free'), rng=0, threshold_px=1.0,
               min_inliers=10, max_samples=200)
