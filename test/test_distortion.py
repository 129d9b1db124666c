"""Radial distortion models: projection, Jacobians, solve_pose(distortion=...), refusals, flag."""

import cv2
from jacobians import numeric_jacobian
import numpy as np
import pytest

from uncal_localizer import solve_pose
from uncal_localizer.core.cameras import make_camera_model
from uncal_localizer.core.cameras.radial import (distort_normalised, make_radial_model, project,
                                                 RadialIntrinsics, undistort_normalised,
                                                 undistort_pixels)
from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import LocalizationError
from uncal_localizer.core.pose_radial import (DistortionUnobservableError, RADIAL_FLAG,
                                              TooFewForDistortionError)
from uncal_localizer.core.solvers import radial1d
from uncal_localizer.core.synthetic import random_scene, SceneConfig

SIZE = (640, 480)
TRUE_K = Intrinsics(800.0, 790.0, 330.0, 250.0)
CONFIG = SceneConfig(intrinsics=TRUE_K)


def distorted_scene(rng, n, k1, k2=0.0):
    """Return (scene, distorted noise-free pixels, the true RadialIntrinsics)."""
    scene = random_scene(rng, n, CONFIG)
    truth = RadialIntrinsics(TRUE_K.fx, TRUE_K.fy, TRUE_K.u0, TRUE_K.v0, k1, k2)
    camera = Candidate(scene.truth.rotation, scene.truth.translation, truth)
    return scene, camera.project(scene.points_world), truth


@pytest.mark.parametrize('name,distortion', [('free', 'radial1'), ('free', 'radial2'),
                                             ('square', 'radial1'), ('focal', 'radial2')])
def test_radial_jacobian_matches_finite_differences(name, distortion):
    rng = np.random.default_rng(3)
    scene, _, _ = distorted_scene(rng, 12, -0.2, 0.05)
    model = make_radial_model(make_camera_model(name, image_size=SIZE), distortion)
    params = model.pack(RadialIntrinsics(800.0, 790.0, 330.0, 250.0, -0.2, 0.05))
    projector = model.projector(np.ascontiguousarray(scene.points_world.T))
    rotation, translation = scene.truth.rotation, scene.truth.translation
    predicted, jac_t, numeric = numeric_jacobian(projector, rotation, translation, params)
    assert np.allclose(jac_t, numeric, rtol=1e-4, atol=1e-3)
    # The prediction is plumb_bob's projection.
    pixels = project(scene.points_world, rotation, translation, model.unpack(params))
    assert np.allclose(predicted, pixels.T.ravel())


def test_undistortion_inverts_distortion_and_agrees_with_opencv():
    rng = np.random.default_rng(4)
    ab = rng.uniform(-0.5, 0.5, (200, 2))
    distorted = distort_normalised(ab, -0.25, 0.08)
    assert np.allclose(undistort_normalised(distorted, -0.25, 0.08), ab, atol=1e-12)
    k = RadialIntrinsics(800.0, 790.0, 330.0, 250.0, -0.25, 0.08)
    pixels = np.column_stack((k.fx * distorted[:, 0] + k.u0, k.fy * distorted[:, 1] + k.v0))
    ours = undistort_pixels(pixels, k)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    raw, d = pixels.reshape(-1, 1, 2), np.array(k.plumb_bob)
    if hasattr(cv2, 'undistortPointsIter'):  # OpenCV 4.6 (the robot's): no criteria keyword
        theirs = cv2.undistortPointsIter(raw, k.matrix, d, None, k.matrix, criteria)
    else:
        theirs = cv2.undistortPoints(raw, k.matrix, d, P=k.matrix, criteria=criteria)
    theirs = theirs.reshape(-1, 2)
    assert np.allclose(ours, theirs, atol=1e-6)


@pytest.mark.parametrize('distortion,k1,k2', [('radial1', -0.3, 0.0), ('radial2', -0.25, 0.1)])
def test_radial_fit_recovers_pose_and_coefficients(distortion, k1, k2):
    rng = np.random.default_rng(5)
    errors, pinhole_errors, nees = [], [], []
    for _ in range(20):
        scene, pixels, truth = distorted_scene(rng, 30, k1, k2)
        noisy = pixels + 0.5 * rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion=distortion,
                         rng=1)
        plain = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=1)
        errors.append(np.linalg.norm(est.camera_position - scene.truth.camera_position))
        pinhole_errors.append(np.linalg.norm(plain.camera_position
                                             - scene.truth.camera_position))
        d = est.distortion
        assert d.model == distortion and isinstance(est.intrinsics, RadialIntrinsics)
        assert np.allclose(d.plumb_bob, est.intrinsics.plumb_bob)
        free = 1 if distortion == 'radial1' else 2
        delta = d.coefficients[:free] - np.array([k1, k2])[:free]
        nees.append(float(delta @ np.linalg.solve(d.covariance, delta)))
        assert est.intrinsics_names[-1] == 'v0'  # the coefficients are in est.distortion
    assert np.median(errors) < 0.04
    assert np.median(errors) < 0.5 * np.median(pinhole_errors)
    # The coefficients' covariance does not understate their error (NEES ~ its dof).
    assert np.mean(nees) < 2.5 * (1 if distortion == 'radial1' else 2)


def test_published_distortion_undistorts_as_the_truth():
    """
    The published K and D (plumb_bob) undistort the detections nearly as the true lens does.

    The residual mismatch is the principal point's uncertainty (the distortion centre):
    about 10 px at n = 30, sigma = 0.5 px with free internals; pinhole D = 0 would leave
    the whole distortion (6 px RMS here, up to 60 px at the corners).
    """
    rng = np.random.default_rng(6)
    rms, raw = [], []
    for _ in range(20):
        scene, pixels, truth = distorted_scene(rng, 30, -0.3)
        noisy = pixels + 0.5 * rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='radial1',
                         rng=2)
        k = est.intrinsics
        ours = cv2.undistortPoints(noisy.reshape(-1, 1, 2), k.matrix, np.array(k.plumb_bob),
                                   P=k.matrix).reshape(-1, 2)
        true = cv2.undistortPoints(noisy.reshape(-1, 1, 2), truth.matrix,
                                   np.array(truth.plumb_bob), P=truth.matrix).reshape(-1, 2)
        # Each into its own pinhole image (P = K): the published one is the image a
        # rectifier makes from CameraInfo; the truth is the truly undistorted detection.
        rms.append(np.sqrt(np.mean(np.sum((ours - true) ** 2, axis=1))))
        raw.append(np.sqrt(np.mean(np.sum((noisy - true) ** 2, axis=1))))
    assert np.median(rms) < 1.0
    assert np.median(rms) < 0.2 * np.median(raw)


def test_auto_keeps_undistorted_data_pinhole_and_frees_distorted_data():
    rng = np.random.default_rng(7)
    kept, freed = 0, 0
    for _ in range(15):
        scene = random_scene(rng, 20, CONFIG)
        noisy = scene.pixels + rng.standard_normal(scene.pixels.shape)
        auto = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='auto', rng=1)
        plain = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=1)
        if auto.distortion is None:
            kept += 1
            assert np.allclose(auto.camera_position, plain.camera_position)
        assert RADIAL_FLAG not in plain.flags or auto.distortion is not None
        _, pixels, _ = distorted_scene(rng, 20, -0.3)
        scene2 = random_scene(rng, 20, CONFIG)
        truth = RadialIntrinsics(*TRUE_K.as_array(), -0.3, 0.0)
        pixels = Candidate(scene2.truth.rotation, scene2.truth.translation,
                           truth).project(scene2.points_world)
        noisy = pixels + rng.standard_normal(pixels.shape)
        auto = solve_pose(scene2.points_world, noisy, image_size=SIZE, distortion='auto',
                          rng=1)
        freed += auto.distortion is not None
    assert kept >= 14
    assert freed >= 14


def test_pinhole_fit_of_distorted_pixels_is_flagged():
    rng = np.random.default_rng(8)
    flagged = clean = 0
    for _ in range(10):
        scene, pixels, _ = distorted_scene(rng, 20, -0.3)
        noisy = pixels + rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=1)
        flagged += RADIAL_FLAG in est.flags
        noisy = scene.pixels + rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=1)
        clean += RADIAL_FLAG not in est.flags
    assert flagged >= 9 and clean >= 9


def test_warm_start_keeps_the_coefficients():
    rng = np.random.default_rng(9)
    scene, pixels, truth = distorted_scene(rng, 20, -0.2)
    noisy = pixels + 0.5 * rng.standard_normal(pixels.shape)
    prior = Candidate(scene.truth.rotation, scene.truth.translation,
                      RadialIntrinsics(780.0, 780.0, 320.0, 240.0, -0.15, 0.0))
    est = solve_pose(scene.points_world, noisy, prior=prior, image_size=SIZE,
                     distortion='radial1')
    assert not est.cold_start
    assert abs(est.distortion.coefficients[0] + 0.2) < 4 * np.sqrt(est.distortion.covariance[0, 0])


def test_refusals():
    rng = np.random.default_rng(10)
    scene, pixels, _ = distorted_scene(rng, 12, -0.2)
    with pytest.raises(TooFewForDistortionError, match='at least 7'):
        solve_pose(scene.points_world[:6], pixels[:6], image_size=SIZE, distortion='radial1')
    with pytest.raises(LocalizationError, match='unknown distortion'):
        solve_pose(scene.points_world, pixels, image_size=SIZE, distortion='fisheye')
    with pytest.raises(LocalizationError, match='calibrated'):
        solve_pose(scene.points_world, pixels, model='calibrated', intrinsics=TRUE_K,
                   distortion='radial1')
    flat = scene.points_world.copy()
    flat[:, 2] = 0.0
    with pytest.raises(DistortionUnobservableError, match='coplanar'):
        solve_pose(flat, pixels, image_size=SIZE, distortion='radial2')
    with pytest.raises(LocalizationError, match="method='reprojection'"):
        solve_pose(scene.points_world, pixels, image_size=SIZE, distortion='radial1',
                   method='ratio')


def _division_pixels(scene, k, half_diagonal=400.0):
    """Return the scene's pixels through the one-parameter division model (bench.distortion's)."""
    truth = scene.truth
    cam = scene.points_world @ truth.rotation.T + truth.translation
    q = cam[:, :2] / cam[:, 2:3] * np.array([truth.intrinsics.fx, truth.intrinsics.fy])
    ru = np.linalg.norm(q, axis=1) / half_diagonal
    rd = (1.0 - np.sqrt(1.0 - 4.0 * k * ru * ru)) / (2.0 * k * ru)
    return q * (rd / ru)[:, None] + np.array([truth.intrinsics.u0, truth.intrinsics.v0])


def _undistorted_control(scene, clean, index) -> tuple:
    """Return (whether auto freed a lens, (auto's, the pinhole fit's centre error)) on clean."""
    centre = scene.truth.camera_position
    auto = solve_pose(scene.points_world, clean, image_size=SIZE, rng=index, distortion='auto')
    pinhole = solve_pose(scene.points_world, clean, image_size=SIZE, rng=index)
    return auto.distortion is not None, (np.linalg.norm(auto.camera_position - centre),
                                         np.linalg.norm(pinhole.camera_position - centre))


def test_auto_with_few_landmarks_frees_the_distortion_that_pays():
    """
    At n = 8 auto frees k1 on most views of a k1 = -0.2 lens and seldom on a pinhole lens.

    With 5 spare equations the 1 % F test (F > 16.3) kept the pinhole fit on 33 of these
    40 distorted views, 8 of them more than twice radial1's error; the two-sided
    K1_SELECTION_ALPHA (10 %) freed k1 on 22, 2 that far off, at the price of k1 on 5
    pinhole views (1 before), whose median error was 1.09 x the pinhole fit's; the
    barrel-sided test (one-sided 10 % for k1 < 0, 1 % for k1 > 0) frees it on 27, none that
    far off, and on 3 pinhole views (median 1.00 x).
    """
    rng = np.random.default_rng(21)
    freed = far_off = needless = 0
    plain_auto, plain = [], []
    for index in range(40):
        scene, pixels, _ = distorted_scene(rng, 8, -0.2)
        noisy = pixels + rng.standard_normal(pixels.shape)
        centre = scene.truth.camera_position
        auto = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=index,
                          distortion='auto')
        radial = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=index,
                            distortion='radial1')
        freed += auto.distortion is not None
        far_off += bool(np.linalg.norm(auto.camera_position - centre)
                        > 2.0 * np.linalg.norm(radial.camera_position - centre))
        clean = scene.pixels + rng.standard_normal(scene.pixels.shape)
        freed_needlessly, (auto_error, pinhole_error) = _undistorted_control(
            scene, clean, index)
        needless += freed_needlessly
        plain_auto.append(auto_error)
        plain.append(pinhole_error)
    assert freed >= 24 and far_off <= 2
    assert needless <= 5
    assert np.median(plain_auto) < 1.1 * np.median(plain)


def test_auto_few_landmarks_test_is_barrel_sided():
    """
    With the fewest spare equations a barrel k1 is tested one-sided, a pincushion one at 1 %.

    n = 8 (5 spare equations): barrel at the one-sided 10 % (F > 2.18), pincushion at 1 %
    (F > 16.3); n = 12 (13): two-sided 20 % either way (F > 1.82; 10 % left 1.12 x the
    floor's error on two of bench.distortion's n = 12 cells); n = 20 (29): 2.5 % either way
    (F > 5.59).
    """
    from scipy.special import fdtri
    from uncal_localizer.core import pose_radial

    def fit(k1):
        return Candidate(np.eye(3), np.zeros(3), RadialIntrinsics(800.0, 800.0, 320.0, 240.0,
                                                                  k1))
    barrel, pincushion = fit(-0.2), fit(0.2)
    assert fdtri(1, 5, 1.0 - pose_radial._k1_alpha(barrel, 5)) == pytest.approx(2.18, abs=0.01)
    assert fdtri(1, 5, 1.0 - pose_radial._k1_alpha(pincushion, 5)) == pytest.approx(
        16.26, abs=0.01)
    assert pose_radial._k1_alpha(barrel, 13) == pose_radial._k1_alpha(pincushion, 13) == \
        pytest.approx(0.2)
    critical = fdtri(1, 13, 1.0 - pose_radial._k1_alpha(barrel, 13))
    assert critical == pytest.approx(1.82, abs=0.01)
    assert pose_radial._k1_alpha(barrel, 29) == pose_radial._k1_alpha(pincushion, 29) == \
        pose_radial.K1_MANY_ALPHA
    assert fdtri(1, 29, 1.0 - pose_radial.K1_MANY_ALPHA) == pytest.approx(5.59, abs=0.01)


def test_auto_with_many_landmarks_frees_a_lens_the_pinhole_absorbs():
    """
    At n = 20 auto frees a pincushion k1 = +0.15 that the 1 % test left to the pinhole fit.

    On these 80 views the 1 % test (F > 7.6) kept the pinhole fit on 4 views that
    K1_MANY_ALPHA (2.5 %, F > 5.59) frees; there auto's median error is below the pinhole
    fit's (measured 0.019 m against 0.033 m), and on undistorted views of the same scenes it
    frees k1 seldom (3 of 80) at no cost in median error (0.99 x the pinhole fit's).
    """
    from scipy.special import fdtri
    rng = np.random.default_rng(23)
    newly, needless = [], 0
    plain_auto, plain = [], []
    for index in range(80):
        scene, pixels, _ = distorted_scene(rng, 20, 0.15)
        noisy = pixels + rng.standard_normal(pixels.shape)
        clean = scene.pixels + rng.standard_normal(scene.pixels.shape)
        centre = scene.truth.camera_position
        auto = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=index,
                          distortion='auto')
        if auto.distortion is not None:
            dof = 2 * auto.num_inliers - 11
            if auto.distortion.statistic < fdtri(1, dof, 0.99):
                pinhole = solve_pose(scene.points_world, noisy, image_size=SIZE, rng=index)
                newly.append((np.linalg.norm(auto.camera_position - centre),
                              np.linalg.norm(pinhole.camera_position - centre)))
        freed_needlessly, (auto_error, pinhole_error) = _undistorted_control(
            scene, clean, index)
        needless += freed_needlessly
        plain_auto.append(auto_error)
        plain.append(pinhole_error)
    assert len(newly) >= 3
    errors = np.array(newly)
    assert np.median(errors[:, 0]) < np.median(errors[:, 1])
    assert needless <= 4
    assert np.median(plain_auto) <= 1.02 * np.median(plain)


def test_auto_radial_fit_in_a_worse_minimum_is_refitted_from_the_pinhole_fit(monkeypatch):
    """A radial1 fit worse than the pinhole fit reached from it is refitted from there."""
    from uncal_localizer.core import pose_radial
    rng = np.random.default_rng(22)
    scene, pixels, _ = distorted_scene(rng, 12, -0.3)
    noisy = pixels + rng.standard_normal(pixels.shape)
    starts, tests = [], []
    fit_distorted, nested_test = pose_radial.fit_distorted, pose_radial._nested_test

    def recording_fit(points, pixels, model, sigmas, prior, *args, **kwargs):
        starts.append((model.terms, prior))
        return fit_distorted(points, pixels, model, sigmas, prior, *args, **kwargs)

    def first_worse(*args):
        stat, critical = nested_test(*args)
        tests.append(stat)
        return (-1.0, critical) if len(tests) == 1 else (stat, critical)

    monkeypatch.setattr(pose_radial, 'fit_distorted', recording_fit)
    monkeypatch.setattr(pose_radial, '_nested_test', first_worse)
    est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='auto', rng=1)
    assert starts[0] == (1, None)
    terms, start = starts[1]
    assert terms == 1 and start is not None
    assert distortion_k1(start) == 0.0  # the pinhole fit, k1 = 0
    assert len(tests) >= 2 and tests[1] > 0.0
    assert est.distortion is not None and abs(est.distortion.coefficients[0] + 0.3) < 0.1


def distortion_k1(candidate) -> float:
    """Return a candidate's k1 (0 for a pinhole)."""
    return float(getattr(candidate.intrinsics, 'k1', 0.0))


def test_auto_frees_k2_for_a_division_lens_with_many_landmarks():
    """
    Division-model data at n = 30, sigma 0.5: auto fits beyond what radial1 can.

    Published as plumb_bob k1, k2 ('radial2'): mostly its division fit converted
    (``solved_in`` 'division'), or k2 freed beside plumb_bob k1.
    """
    rng = np.random.default_rng(23)
    chosen, errors, radial = [], [], []
    for index in range(15):
        scene = random_scene(rng, 30, CONFIG)
        noisy = _division_pixels(scene, -0.2) + 0.5 * rng.standard_normal((30, 2))
        centre = scene.truth.camera_position
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='auto',
                         rng=index)
        one = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='radial1',
                         rng=index)
        chosen.append(est.distortion.model)
        errors.append(np.linalg.norm(est.camera_position - centre))
        radial.append(np.linalg.norm(one.camera_position - centre))
    assert chosen.count('radial2') >= 10
    assert np.mean(errors) < np.mean(radial)


def test_published_undistortion_is_at_the_floor_and_a_pinhole_image():
    """
    Where the 0.7 px of the published undistortion comes from: the ML floor, not D.

    The ML fit of the true model started from the truth mismatches the truly undistorted
    points as much (each in its own pinhole image: its K differs from the truth's within
    the principal point's uncertainty); up to the homography between the two pinhole
    images the published K and D undistort to within 0.3 px RMS (lines come out straight).
    """
    from uncal_localizer.core.refine import refine
    rng = np.random.default_rng(6)
    model = make_radial_model(make_camera_model('free', image_size=SIZE), 'radial1')
    ours, floor, aligned = [], [], []

    def undistort(pixels, k):
        return cv2.undistortPoints(pixels.reshape(-1, 1, 2), k.matrix, np.array(k.plumb_bob),
                                   P=k.matrix).reshape(-1, 2)

    def rms(a, b):
        return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))

    for _ in range(20):
        scene, pixels, truth = distorted_scene(rng, 30, -0.3)
        noisy = pixels + 0.5 * rng.standard_normal(pixels.shape)
        est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='radial1',
                         rng=2)
        ml = refine(scene.points_world, noisy, Candidate(scene.truth.rotation,
                                                         scene.truth.translation, truth),
                    model, robust_loss='linear')
        true = undistort(noisy, truth)
        published = undistort(noisy, est.intrinsics)
        ours.append(rms(published, true))
        floor.append(rms(undistort(noisy, ml.candidate.intrinsics), true))
        homography, _ = cv2.findHomography(published, true, 0)
        mapped = cv2.perspectiveTransform(published.reshape(-1, 1, 2), homography)
        aligned.append(rms(mapped.reshape(-1, 2), true))
    assert np.median(ours) < 1.1 * np.median(floor)
    assert np.median(aligned) < 0.3


def test_auto_cold_start_skips_the_pinhole_refit_for_a_clear_distortion(monkeypatch):
    """
    With n = 30, k1 = -0.3 the Wald test at the radial fit frees k1 without a pinhole refit.

    The pinhole refit from a distorted optimum takes tens of iterations; WALD_SHORTCUT keeps
    the cold start near radial1's cost where the answer is not in doubt.
    """
    from uncal_localizer.core import pose_radial
    from uncal_localizer.core.cameras.radial import RadialCameraModel
    rng = np.random.default_rng(24)
    scene, pixels, _ = distorted_scene(rng, 30, -0.3)
    noisy = pixels + rng.standard_normal(pixels.shape)
    pinhole_refits = []
    original = pose_radial.refine

    def counting(points, pixels, start, model, **kwargs):
        if not isinstance(model, RadialCameraModel):
            pinhole_refits.append(model.name)
        return original(points, pixels, start, model, **kwargs)

    monkeypatch.setattr(pose_radial, 'refine', counting)
    est = solve_pose(scene.points_world, noisy, image_size=SIZE, distortion='auto', rng=1)
    assert est.distortion is not None
    assert est.distortion.statistic > pose_radial.WALD_SHORTCUT * est.distortion.threshold
    assert pinhole_refits == []


def test_the_seven_point_radial_camera_is_exact_and_its_ransac_stops_early(monkeypatch):
    """
    A 7-point sample fixes the 1-D radial camera: its 7 x 8 system's null vector.

    The thin SVD of a 7 x 8 matrix has no null vector (7 right singular vectors), so a
    sample must take the full one; with it, 4 mis-identified landmarks among 30 are found
    in a few samples instead of the whole budget.
    """
    rng = np.random.default_rng(1)
    scene = random_scene(rng, 30)
    k = scene.truth.intrinsics
    offsets = scene.pixels - np.array([k.u0, k.v0])
    pick = rng.choice(30, 7, replace=False)
    p12 = radial1d.radial_camera(scene.points_world[pick], offsets[pick])
    assert radial1d.radial_residuals(scene.points_world, offsets, p12).max() < 1e-6
    wrong = offsets.copy()
    wrong[:4] = offsets[[1, 2, 3, 0]]
    calls = []
    original = radial1d.radial_camera

    def counted(*args):
        calls.append(1)
        return original(*args)

    monkeypatch.setattr(radial1d, 'radial_camera', counted)
    found, inliers = radial1d.robust_radial_camera(scene.points_world, wrong, 3.0,
                                                   np.random.default_rng(0), 100)
    assert found is not None
    assert not inliers[:4].any() and inliers[4:].all()
    assert len(calls) < 50
