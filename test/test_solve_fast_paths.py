"""
The short paths of the solvers give the numbers of the plain numpy / scipy calls they replace.

A solve's speed comes partly from doing the same arithmetic with fewer wrapper calls: the
seeded Generator made on first draw, memoised critical values, the 1 x 1 Wald solve, the
plumb_bob conversion's scalar 2 x 2 solves, the 1-D radial camera's normalisation. Each is
checked here bit for bit against the straightforward form (random and degenerate inputs).
Others regroup the arithmetic and are checked to rounding: the projectors' table x
monomials product against the Jacobian written out, the score test's k1 row from the
pinhole projection, the covariance formed on first read, the conversion radii in one pass.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.special import chdtri, fdtri

from uncal_localizer import solve_pose
from uncal_localizer.core import pose, pose_radial
from uncal_localizer.core.cameras import make_camera_model, project_with_jacobian
from uncal_localizer.core.cameras.radial import (_nearest_plumb_bob, conversion_radii,
                                                 division_lens, DivisionCameraModel,
                                                 make_radial_model)
from uncal_localizer.core.candidate import Intrinsics
from uncal_localizer.core.refine import refine
from uncal_localizer.core.rotations import exp_so3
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


def _pose_and_points(seed: int, n: int = 30):
    rng = np.random.default_rng(seed)
    points_t = np.ascontiguousarray((rng.standard_normal((n, 3)) + (0.0, 0.0, 5.0)).T)
    rotation = exp_so3(0.2 * rng.standard_normal(3))
    return points_t, rotation, 0.2 * rng.standard_normal(3)


def _plain_pinhole(points_t, rotation, translation, fx, fy, u0, v0):
    """Return (u; v, depths, J^T pose rows) written out point by point (cameras' docstring)."""
    cam = rotation @ points_t + translation[:, None]
    a, b, iz = cam[0] / cam[2], cam[1] / cam[2], 1.0 / cam[2]
    zero = np.zeros_like(a)
    rows_u = [fx * iz, zero, -fx * a * iz, -fx * a * b, fx * (1.0 + a * a), -fx * b]
    rows_v = [zero, fy * iz, -fy * b * iz, -fy * (1.0 + b * b), fy * a * b, fy * a]
    jac_t = np.array([np.concatenate((u, v)) for u, v in zip(rows_u, rows_v)])
    return np.concatenate((fx * a + u0, fy * b + v0)), cam[2], jac_t, a, b


@pytest.mark.parametrize('name', ['free', 'square', 'focal', 'calibrated'])
def test_the_pinhole_projector_table_gives_the_written_out_jacobian(name):
    """The table x monomials product is the point-by-point projection and Jacobian."""
    k = Intrinsics(812.0, 797.0, 331.0, 247.0)
    model = make_camera_model(name, principal_point=(331.0, 247.0), intrinsics=k)
    for seed in range(5):
        points_t, rotation, translation = _pose_and_points(seed)
        params = model.pack(k)
        predicted, depth, jac_t = model.projector(points_t)(rotation, translation, params)
        fx, fy, u0, v0 = model.expand(params)
        plain, plain_depth, pose_rows, a, b = _plain_pinhole(points_t, rotation, translation,
                                                             fx, fy, u0, v0)
        assert np.allclose(predicted, plain, rtol=1e-14, atol=1e-12)
        assert np.array_equal(depth, plain_depth)
        assert jac_t.shape == (model.n_parameters, 2 * points_t.shape[1])
        assert np.allclose(jac_t[:6], pose_rows, rtol=1e-13, atol=1e-10)
        ones, zeros = np.ones_like(a), np.zeros_like(a)
        internals = {'free': [(a, zeros), (zeros, b), (ones, zeros), (zeros, ones)],
                     'square': [(a, b), (ones, zeros), (zeros, ones)],
                     'focal': [(a, b)], 'calibrated': []}[name]
        for row, (u, v) in zip(jac_t[6:], internals):
            assert np.allclose(row, np.concatenate((u, v)), rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize('name', ['free', 'square', 'focal'])
def test_the_k1_row_is_the_radial_projectors_at_zero_distortion(name):
    pinhole = make_camera_model(name, principal_point=(331.0, 247.0))
    radial = make_radial_model(pinhole, 'radial1')
    k = Intrinsics(812.0, 797.0, 331.0, 247.0)
    points_t, rotation, translation = _pose_and_points(3)
    params = radial.pack(k)
    params[-1] = 0.0
    expected = radial.projector(points_t)(rotation, translation, params)
    got = pinhole.projector(points_t).with_k1_row(rotation, translation, pinhole.pack(k))
    for a, b in zip(got, expected):
        assert a.shape == b.shape
        assert np.allclose(a, b, rtol=1e-13, atol=1e-10)


def test_the_division_projectors_lens_is_division_lens():
    model = DivisionCameraModel('free', None, 1)
    projector = model.projector(_pose_and_points(0)[0])
    r2 = np.linspace(0.0, 2.0, 41)
    for lam in (-0.8, -0.2, 0.0, 0.1, 0.5):  # 0.5: clamped at the discriminant's floor
        lens, slope, derivative = division_lens(r2, lam)
        got = projector._lens(r2, np.array([1.0, 1.0, 0.0, 0.0, lam]))
        assert np.array_equal(got[0], lens) and np.array_equal(got[2], derivative)
        assert np.array_equal(got[1], 2.0 * slope)


@pytest.mark.parametrize('mask, sigmas', [(False, False), (True, False), (True, True)])
def test_the_covariance_read_later_is_the_information_inverse(mask, sigmas):
    """The deferred covariance is sigma2 (J^T W J)^-1 at the fit, in REP 103 order."""
    points, pixels = _distorted_scene(2, k1=0.0, wrong=0)
    n = len(points)
    start = solve_pose(points, pixels, image_size=SIZE, rng=0).as_candidate()
    chosen = np.arange(n) % 5 != 0 if mask else None
    sig = np.linspace(0.8, 1.3, n) if sigmas else None
    model = make_camera_model('free')
    fitted = refine(points, pixels, start, model, sigmas=sig, mask=chosen)
    # An evaluation only (max_iterations=0) stays where it is: its covariance is exactly
    # the information inverse there.
    result = refine(points, pixels, fitted.candidate, model, sigmas=sig, mask=chosen,
                    max_iterations=0)
    assert result.iterations == 0 and np.array_equal(result.params, fitted.params)
    c = result.candidate
    _, _, jac = project_with_jacobian(points, c.rotation, c.camera_position, model,
                                      result.params)
    w = result.weights
    information = jac.T @ (jac * np.concatenate((w, w))[:, None])
    expected = result.sigma2 * np.linalg.inv(information)
    assert np.allclose(result.covariance, expected, rtol=1e-9, atol=1e-15)
    assert np.array_equal(result.pose_covariance, result.covariance[:6, :6])
    assert np.array_equal(result.intrinsics_covariance, result.covariance[6:, 6:])
    assert result.covariance is result.covariance  # formed once
    # The fit's own (from the Jacobian before its last, linearised step) is within it.
    scaled = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    assert np.max(np.abs(fitted.covariance - expected) / scaled) < 1e-3
    # leverage=True forms the inverse at once; the covariance is the same.
    eager = refine(points, pixels, start, model, sigmas=sig, mask=chosen, leverage=True)
    assert np.array_equal(eager.covariance, fitted.covariance)


def _radial_score_plain(points, pixels, estimate, pinhole, sigmas):
    """Return the score test as it was written: the radial1 projector and np.linalg.solve."""
    inliers = np.asarray(estimate.inliers, dtype=bool)
    pts, pix = points[inliers], pixels[inliers]
    model = make_radial_model(pinhole, 'radial1')
    params = model.pack(estimate.intrinsics)
    params[-1] = 0.0
    predicted, _, jac_t = model.projector(np.ascontiguousarray(pts.T))(
        estimate.rotation, estimate.translation, params)
    residual = predicted - np.ascontiguousarray(pix.T).ravel()
    weight = np.ones(2 * len(pts)) if sigmas is None else np.tile(
        1.0 / np.square(sigmas[inliers]), 2)
    jw = jac_t * weight
    hessian, gradient = jw @ jac_t.T, jw @ residual
    dof = 2 * len(pts) - pinhole.n_parameters
    sigma2 = 1.0 if sigmas is not None else float(residual @ (weight * residual)) / dof
    solved = np.linalg.solve(hessian[:-1, :-1],
                             np.column_stack((gradient[:-1], hessian[:-1, -1])))
    effective = gradient[-1] - hessian[:-1, -1] @ solved[:, 0]
    variance = hessian[-1, -1] - hessian[:-1, -1] @ solved[:, 1]
    return effective * effective / variance / sigma2


@pytest.mark.parametrize('k1, sigmas', [(0.0, False), (-0.2, False), (-0.05, True)])
def test_the_score_test_is_the_plain_one(k1, sigmas):
    points, pixels = _distorted_scene(4, k1=k1, wrong=3)
    sig = np.full(len(points), 1.0) if sigmas else None
    estimate = solve_pose(points, pixels, image_size=SIZE, rng=0, sigmas=sig)
    pinhole = make_camera_model('free')
    statistic, dof = pose_radial.radial_score(points, pixels, estimate, pinhole, sig)
    expected = _radial_score_plain(points, pixels, estimate, pinhole, sig)
    assert dof == 2 * estimate.num_inliers - 10
    assert statistic == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_the_conversion_radii_are_the_plain_grid_and_landmarks():
    k = Intrinsics(805.0, 795.0, 327.0, 251.0)
    pixels = np.random.default_rng(0).uniform((0.0, 0.0), SIZE, (25, 2))
    u = (SIZE[0] * np.linspace(0.0, 1.0, 9) - k.u0) / k.fx
    v = (SIZE[1] * np.linspace(0.0, 1.0, 7) - k.v0) / k.fy
    grid = ((u * u)[None, :] + (v * v)[:, None]).ravel()
    ab = (pixels - (k.u0, k.v0)) / (k.fx, k.fy)
    expected = np.concatenate((grid, np.sum(ab * ab, axis=1)))
    assert np.allclose(conversion_radii(k, SIZE, pixels), expected, rtol=1e-15, atol=0.0)
    assert np.allclose(conversion_radii(k, SIZE), grid, rtol=1e-15, atol=0.0)


def test_the_solves_replace_is_dataclasses_replace():
    points, pixels = _distorted_scene(6, wrong=0)
    estimate = solve_pose(points, pixels, image_size=SIZE, rng=0, distortion='auto')
    assert estimate.distortion is not None
    ours = pose_radial.replace(estimate, flags=('x',), rms_px=1.5)
    theirs = dataclasses.replace(estimate, flags=('x',), rms_px=1.5)
    assert type(ours) is type(theirs)
    for f in dataclasses.fields(theirs):
        assert getattr(ours, f.name) is getattr(theirs, f.name)
    lens = pose_radial.replace(estimate.distortion, statistic=3.0)
    assert lens.statistic == 3.0 and lens.coefficients is estimate.distortion.coefficients
    with pytest.raises(dataclasses.FrozenInstanceError):
        lens.statistic = 4.0  # still frozen
    with pytest.raises(TypeError):
        pose_radial.replace(estimate, no_such_field=1)


def test_a_masked_out_point_does_not_move_a_huber_fit():
    """Far-off points left out by the mask change neither the fit nor its weights."""
    points, pixels = _distorted_scene(8, k1=0.0, wrong=0)
    start = solve_pose(points, pixels, image_size=SIZE, rng=0).as_candidate()
    mask = np.arange(len(points)) >= 5
    far = pixels.copy()
    far[:5] += 300.0  # beyond the Huber scale, and outside the mask
    model = make_camera_model('free')
    masked = refine(points, far, start, model, robust_loss='huber', loss_scale_px=3.0,
                    mask=mask)
    subset = refine(points[mask], pixels[mask], start, model, robust_loss='huber',
                    loss_scale_px=3.0)
    assert masked.iterations == subset.iterations
    assert np.allclose(masked.params, subset.params, rtol=1e-12)
    assert masked.cost == pytest.approx(subset.cost, rel=1e-10)
    assert np.array_equal(masked.weights[:5], np.zeros(5))
    assert np.allclose(masked.weights[5:], subset.weights, rtol=1e-12)
