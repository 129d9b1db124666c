"""
The short paths of the solvers give the numbers of the plain numpy / scipy calls they replace.

A solve's speed comes partly from doing the same arithmetic with fewer wrapper calls: the
seeded Generator made on first draw, memoised critical values, the 1 x 1 Wald solve, the
plumb_bob conversion's scalar 2 x 2 solves, the 1-D radial camera's normalisation. Each is
checked here bit for bit against the straightforward form (random and degenerate inputs).
"""

import math

import numpy as np
import pytest
from scipy.special import chdtri, fdtri

from uncal_localizer import solve_pose
from uncal_localizer.core import pose, pose_radial
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.radial import _nearest_plumb_bob, make_radial_model
from uncal_localizer.core.solvers import radial1d
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)
CONFIG = SceneConfig(intrinsics=Intrinsics(800.0, 800.0, 330.0, 250.0))


def _distorted_scene(seed: int, n: int = 30, k1: float = -0.2, wrong: int = 4):
    """Return (points, pixels) of a Brown-distorted scene with ``wrong`` swapped ids."""
    rng = np.random.default_rng(seed)
    scene = random_scene(rng, n, CONFIG)
    cam = scene.points_world @ scene.truth.rotation.T + scene.truth.translation
    ab = cam[:, :2] / cam[:, 2:3]
    ab = ab * (1.0 + k1 * np.sum(ab * ab, axis=1))[:, None]
    pixels = ab * 800.0 + (330.0, 250.0) + rng.standard_normal((n, 2))
    pixels[:wrong] = pixels[np.roll(np.arange(wrong), 1)]
    return scene.points_world, pixels


def _same(a, b) -> None:
    assert np.array_equal(a.rotation, b.rotation)
    assert np.array_equal(a.translation, b.translation)
    assert a.intrinsics == b.intrinsics
    assert np.array_equal(a.covariance, b.covariance)
    assert np.array_equal(a.inliers, b.inliers)
    assert a.flags == b.flags


@pytest.mark.parametrize('distortion', ['none', 'radial1', 'auto'])
def test_an_int_seed_draws_the_stream_of_default_rng(distortion):
    """rng=7 (made on first draw) and rng=default_rng(7) give the same cold solve."""
    points, pixels = _distorted_scene(3)
    by_seed = solve_pose(points, pixels, image_size=SIZE, rng=7, distortion=distortion)
    by_generator = solve_pose(points, pixels, image_size=SIZE,
                              rng=np.random.default_rng(7), distortion=distortion)
    _same(by_seed, by_generator)


def test_the_seeded_generator_is_made_once_and_forwards_draws():
    lazy = pose._SeededRng(11)
    assert lazy._made is None  # nothing drawn: nothing made
    reference = np.random.default_rng(11)
    drawn = lazy.choice(30, 7, replace=False)
    assert np.array_equal(drawn, reference.choice(30, 7, replace=False))
    assert lazy.random() == reference.random()
    assert pose._generator(lazy) is lazy.generator
    assert pose._generator(reference) is reference


def test_memoised_critical_values_are_scipys():
    for dof, alpha in ((1, 0.01), (1, 0.2), (2, 0.1)):
        assert pose_radial.chdtri(dof, alpha) == chdtri(dof, alpha)
    for dfn, dfd, p in ((1, 5, 0.8), (1, 49, 0.99), (2, 28, 0.9)):
        assert pose_radial.fdtri(dfn, dfd, p) == fdtri(dfn, dfd, p)


def test_the_wald_test_of_one_coefficient_is_the_lapack_solve():
    points, pixels = _distorted_scene(5, wrong=0)
    fit = solve_pose(points, pixels, image_size=SIZE, rng=0, distortion='radial1')
    model = make_radial_model(make_camera_model('free'), 'radial1')
    statistic, critical = pose_radial._wald_test(fit, model, False)
    k = np.asarray(fit.distortion.coefficients[:1])
    expected = float(k @ np.linalg.solve(fit.distortion.covariance, k))
    assert statistic == expected and statistic > critical > 0.0


def _nearest_plain(lam, q):
    """Return the conversion's solution on arrays (the form before the scalar solves)."""
    s = lam[:, None] * q[None, :]
    m = 1.0 / ((1.0 + s) * (1.0 + s))
    g = (1.0 - s) * m
    w = q * q * q * g * g * m * m
    wm, qm = w * m, q * m
    a, wmq = wm.sum(1), wm * qm
    b, c = wmq.sum(1), (wmq * qm).sum(1)
    y0, y1 = lam * w.sum(1), lam * (w * qm).sum(1)
    det = a * c - b * b
    return np.column_stack(((c * y0 - b * y1) / det, (a * y1 - b * y0) / det))


def test_the_plumb_bob_conversion_solves_as_the_arrays_do():
    rng = np.random.default_rng(0)
    for trial in range(300):
        lam = rng.uniform(-1.0, 0.5) + np.array([-1e-6, 0.0, 1e-6])
        q = rng.uniform(0.0, 1.5, int(rng.integers(2, 120)))
        with np.errstate(all='ignore'):  # lam q = -1 (a pole) gives inf / NaN on both ways
            assert np.array_equal(_nearest_plumb_bob(lam, q), _nearest_plain(lam, q),
                                  equal_nan=True)
    # A singular system (no radius off the centre) gives the arrays' NaN, not an exception.
    with np.errstate(all='ignore'):
        singular = _nearest_plumb_bob(np.array([-0.2, -0.2, -0.2]), np.zeros(5))
        assert np.array_equal(singular, _nearest_plain(np.array([-0.2] * 3), np.zeros(5)),
                              equal_nan=True)
    assert np.isnan(singular).all()


def test_the_radial_cameras_normalisation_is_the_plain_one():
    rng = np.random.default_rng(1)
    for trial in range(200):
        points = rng.standard_normal((int(rng.integers(7, 60)), 3)) * 3.0 + rng.normal(0, 5, 3)
        homogeneous, transform = radial1d._normalise(points)
        mean = points.mean(axis=0)
        scale = math.sqrt(float(np.mean(np.sum((points - mean) ** 2, axis=1))))
        plain = np.eye(4)
        plain[:3, :3] /= scale
        plain[:3, 3] = -mean / scale
        assert np.array_equal(transform, plain)
        assert np.array_equal(homogeneous, np.column_stack(((points - mean) / scale,
                                                            np.ones(len(points)))))
        rows = rng.standard_normal((len(points), 3))
        assert np.array_equal(radial1d._row_norms(rows), np.linalg.norm(rows, axis=1))
