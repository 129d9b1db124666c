"""Sec. 3 special cases: rotation about Z (3.1), ceiling structure (3.2), about Y (3.3)."""

import math

import numpy as np
import pytest

from uncal_localizer.core.candidate import Candidate, Intrinsics
from uncal_localizer.core.errors import DegenerateConfigurationError, TooFewLandmarksError
from uncal_localizer.core.solvers.ceiling_structure import (measurement_matrix,
                                                            solve_ceiling_structure)
from uncal_localizer.core.solvers.rotation_y import (rotation_about_y, solve_rotation_y,
                                                     t1_eq23)
from uncal_localizer.core.solvers.rotation_z import (rotation_about_z, solve_rotation_z,
                                                     t3_over_z_eq10, tan_theta_eq9)

K1 = Intrinsics(800.0, 780.0, 330.0, 250.0)
K2 = Intrinsics(620.0, 640.0, 300.0, 260.0)


def upward_camera(theta: float, centre, k: Intrinsics = K1) -> Candidate:
    """Return the Eq. 7 camera: rotation theta about Z, looking along +Z from centre."""
    rotation = rotation_about_z(theta)
    return Candidate(rotation, -rotation @ np.asarray(centre, dtype=float), k)


def ceiling_scene(rng: np.random.Generator, n_on: int = 5, n_off: int = 3):
    """Return (theta, camera, points): ceiling points on Z = 0, sticks hanging below."""
    theta = rng.uniform(-math.pi, math.pi)
    cam = upward_camera(theta, (rng.uniform(-1, 1), rng.uniform(-1, 1), -2.5))
    pts = np.column_stack((rng.uniform(-1.5, 1.5, (n_on + n_off, 2)), np.zeros(n_on + n_off)))
    pts[n_on:, 2] = rng.uniform(-1.2, -0.3, n_off)
    return theta, cam, pts


# --- Sec. 3.1 -------------------------------------------------------------------------

def test_rotation_z_exact_without_noise() -> None:
    rng = np.random.default_rng(1)
    for _ in range(30):
        _, cam, pts = ceiling_scene(rng)
        (est,) = solve_rotation_z(pts, cam.project(pts))
        assert np.allclose(est.rotation, cam.rotation, atol=1e-9)
        assert np.allclose(est.translation, cam.translation, atol=1e-8)
        assert np.allclose(est.intrinsics.as_array(), K1.as_array(), atol=1e-6)


def test_rotation_z_noisy_error_scales_with_noise() -> None:
    rng = np.random.default_rng(2)
    errors = {0.1: [], 1.0: []}
    for _ in range(40):
        _, cam, pts = ceiling_scene(rng, 6, 4)
        for sigma in errors:
            (est,) = solve_rotation_z(pts, cam.project(pts) + sigma * rng.standard_normal((10, 2)))
            errors[sigma].append(np.linalg.norm(est.camera_position - cam.camera_position))
    low, high = np.sqrt(np.mean(np.square(errors[0.1]))), np.sqrt(np.mean(np.square(errors[1.0])))
    assert high < 0.1 and 5.0 < high / low < 20.0  # linear in the noise


def test_eq9_both_printed_expressions_are_correct() -> None:
    rng = np.random.default_rng(3)
    theta, cam, pts = ceiling_scene(rng)
    pix = cam.project(pts)
    k = (pix[0, 0] - pix[1, 0]) / (pix[0, 0] - pix[2, 0])
    j = (pix[0, 1] - pix[1, 1]) / (pix[0, 1] - pix[2, 1])
    from_k, from_j = tan_theta_eq9(k, j, pts[0], pts[1], pts[2])
    assert from_k == pytest.approx(math.tan(theta), rel=1e-9)
    assert from_j == pytest.approx(math.tan(theta), rel=1e-9)


def test_eq10_typo_plus_k_ik_should_be_minus() -> None:
    """Eq. 10 prints (a_i + t1 + K_ik) / (...): the numerator sign of K_ik (J_ik) is wrong."""
    rng = np.random.default_rng(4)
    theta, cam, pts = ceiling_scene(rng)
    pix = cam.project(pts)
    i, kk, j = 0, 1, 6  # i, k on the ceiling, j off it
    k_inv = (pix[i, 0] - pix[j, 0]) / (pix[i, 0] - pix[kk, 0])
    j_inv = (pix[i, 1] - pix[j, 1]) / (pix[i, 1] - pix[kk, 1])
    t1, t2, t3 = cam.translation
    truth = t3 / pts[j, 2]
    corrected = t3_over_z_eq10(theta, t1, t2, k_inv, j_inv, pts[i], pts[j], pts[kk])
    assert np.allclose(corrected, truth, rtol=1e-9)
    c, s = math.cos(theta), math.sin(theta)
    a = pts[:, 0] * c + pts[:, 1] * s
    k_ik = k_inv * (a[i] - a[kk])
    printed = (a[i] + t1 + k_ik) / (k_ik + a[j] - a[i])
    assert abs(printed - truth) > 1e-3 * abs(truth)


def test_eq11_one_off_ceiling_landmark_is_not_enough() -> None:
    """The paper's "at least one landmark off the plane": the pixel Jacobian has rank 7 < 8."""
    rng = np.random.default_rng(5)
    theta, cam, pts = ceiling_scene(rng, 3, 1)

    def pixels(params):
        c = Candidate(rotation_about_z(params[0]), params[1:4], Intrinsics(*params[4:]))
        return c.project(pts).ravel()

    x0 = np.concatenate(([theta], cam.translation, K1.as_array()))
    jac = np.column_stack([(pixels(x0 + d) - pixels(x0 - d)) / 2e-6
                           for d in 1e-6 * np.eye(8)])
    sv = np.linalg.svd(jac / np.linalg.norm(jac, axis=0), compute_uv=False)
    assert sv[-1] < 1e-6 * sv[0] and sv[-2] > 1e-3 * sv[0]
    with pytest.raises(DegenerateConfigurationError, match='>= 2 landmarks off it'):
        solve_rotation_z(np.vstack((pts, pts[:1] + (0.3, 0.2, 0.0))),
                         np.vstack((cam.project(pts), cam.project(pts[:1] + (0.3, 0.2, 0.0)))))


def test_rotation_z_refusals() -> None:
    rng = np.random.default_rng(6)
    _, cam, pts = ceiling_scene(rng)
    lifted = pts + (0.0, 0.0, -0.5)  # nothing on Z = 0
    with pytest.raises(DegenerateConfigurationError, match='ceiling plane Z = 0'):
        solve_rotation_z(lifted, cam.project(lifted))
    line = pts.copy()
    line[:5, 1] = 0.3
    with pytest.raises(DegenerateConfigurationError, match='collinear'):
        solve_rotation_z(line, cam.project(line))
    with pytest.raises(TooFewLandmarksError):
        solve_rotation_z(pts[:4], cam.project(pts[:4]))


# --- Sec. 3.2 -------------------------------------------------------------------------

def two_views(rng, theta, n=6):
    pts = np.column_stack((rng.uniform(-1.5, 1.5, (n, 2)), np.zeros(n)))
    pts -= (pts[0, 0], pts[0, 1], 0.0)
    ref = upward_camera(0.0, (0.2, -0.1, -2.5), K1)
    other = upward_camera(theta, (0.5, 0.3, -2.2), K2)
    return pts, ref.project(pts), other.project(pts)


@pytest.mark.parametrize('theta', [0.4, -1.0, 2.5, -2.2])
def test_ceiling_structure_exact_without_noise(theta: float) -> None:
    rng = np.random.default_rng(7)
    pts, ref, other = two_views(rng, theta)
    length = float(np.linalg.norm(pts[1] - pts[3]))
    got, xy = solve_ceiling_structure(ref, other, (1, 3, length))
    assert got == pytest.approx(theta, abs=1e-8)
    assert np.abs(xy - pts[:, :2]).max() < 1e-8


def test_ceiling_structure_noisy() -> None:
    rng = np.random.default_rng(8)
    errs = []
    for theta in np.linspace(-2.8, 2.8, 12):
        if min(abs(math.remainder(theta, math.pi / 2)), 1.0) < 0.2:
            continue
        pts, ref, other = two_views(rng, theta, 8)
        length = float(np.linalg.norm(pts[1] - pts[2]))
        got, xy = solve_ceiling_structure(ref + 0.3 * rng.standard_normal(ref.shape),
                                          other + 0.3 * rng.standard_normal(ref.shape),
                                          (1, 2, length))
        errs.append((abs(math.remainder(got - theta, 2 * math.pi)), np.abs(xy - pts[:, :2]).max()))
    errs = np.array(errs)
    assert errs[:, 0].max() < 0.02 and errs[:, 1].max() < 0.05


def test_eq14_typo_m_is_4x6_not_4x8() -> None:
    """Eq. 14 says M is 4 x 8, but X of Eq. 15 has 6 entries: A (Eq. 17) is 8 x 6, rank 5."""
    rng = np.random.default_rng(9)
    pts, ref, other = two_views(rng, 0.7, 4)
    a = measurement_matrix(ref, other, 0.7)
    assert a.shape == (8, 6)
    sv = np.linalg.svd(a, compute_uv=False)
    assert sv[-1] < 1e-12 * sv[0] and sv[-2] > 1e-4 * sv[0]


def test_det_polynomial_has_the_mirror_root() -> None:
    """det(A^T A) = 0 at theta and at -theta (mirrored structure): signs pick theta."""
    rng = np.random.default_rng(10)
    pts, ref, other = two_views(rng, 0.7, 5)
    for root in (0.7, -0.7):
        sv = np.linalg.svd(measurement_matrix(ref, other, root), compute_uv=False)
        assert sv[-1] < 1e-10 * sv[0]
    got, _ = solve_ceiling_structure(ref, other, (1, 2, 1.0))
    assert got == pytest.approx(0.7, abs=1e-8)


@pytest.mark.parametrize('theta', [0.0, math.pi / 2, math.pi])
def test_ceiling_structure_refuses_degenerate_rotations(theta: float) -> None:
    rng = np.random.default_rng(11)
    _, ref, other = two_views(rng, theta)
    with pytest.raises(DegenerateConfigurationError, match='90 deg'):
        solve_ceiling_structure(ref, other, (1, 2, 1.0))


def test_ceiling_structure_refuses_too_few_or_collinear() -> None:
    rng = np.random.default_rng(12)
    _, ref, other = two_views(rng, 0.6)
    with pytest.raises(TooFewLandmarksError):
        solve_ceiling_structure(ref[:3], other[:3], (0, 1, 1.0))
    line = np.column_stack((np.linspace(0, 100, 5), np.linspace(0, 50, 5)))
    with pytest.raises(DegenerateConfigurationError, match='collinear'):
        solve_ceiling_structure(line, other[:5], (0, 1, 1.0))


# --- Sec. 3.3 -------------------------------------------------------------------------

CONFIG = np.array([[0.0, -1.0, 0.0], [0.0, 0.5, 0.0], [1.2, -0.3, 0.0], [-0.8, 0.7, 0.0],
                   [0.0, 0.2, 1.1], [0.5, 0.4, 0.6]])


def horizontal_camera(theta: float, offset=(0.3, 0.1, -0.2), distance: float = 3.5):
    rotation = rotation_about_y(theta)
    centre = -distance * rotation[2] + np.asarray(offset)
    return Candidate(rotation, -rotation @ centre, K1)


@pytest.mark.parametrize('theta', [0.5, -0.7, 2.8, 1.57, -2.0])
def test_rotation_y_exact_without_noise(theta: float) -> None:
    cam = horizontal_camera(theta)
    (est,) = solve_rotation_y(CONFIG, cam.project(CONFIG))
    assert np.allclose(est.rotation, cam.rotation, atol=1e-9)
    assert np.allclose(est.translation, cam.translation, atol=1e-8)
    assert np.allclose(est.intrinsics.as_array(), K1.as_array(), atol=1e-6)


def test_rotation_y_noisy_error_scales_with_noise() -> None:
    rng = np.random.default_rng(13)
    errors = {0.01: [], 0.1: []}
    for theta in np.linspace(-2.5, 2.5, 10):
        cam = horizontal_camera(theta)
        for sigma in errors:
            (est,) = solve_rotation_y(CONFIG, cam.project(CONFIG)
                                      + sigma * rng.standard_normal((6, 2)))
            errors[sigma].append(np.linalg.norm(est.camera_position - cam.camera_position))
    low, high = (np.sqrt(np.mean(np.square(errors[s]))) for s in (0.01, 0.1))
    assert high < 0.5 and 5.0 < high / low < 20.0


def test_eq20_typo_printed_ratios_are_identically_one() -> None:
    """Eq. 20 prints K_l = (u_i-u_l)/(u_i-u_l), J_l = (v_i-v_l)/(v_i-v_l), Y_i - Y_l on top."""
    theta = 0.6
    cam = horizontal_camera(theta)
    pix = cam.project(CONFIG)
    i, j, el = 0, 1, 3
    t2, t3 = cam.translation[1], cam.translation[2]
    y = CONFIG[:, 1]
    x_l = CONFIG[el, 0]
    corrected_rhs = (y[i] - y[j]) / ((y[i] + t2) - (y[el] + t2) / (1 - x_l * math.sin(theta) / t3))
    printed_rhs = (y[i] - y[el]) / ((y[i] + t2) - (y[el] + t2) / (1 - x_l * math.sin(theta) / t3))
    measured = (pix[i, 1] - pix[j, 1]) / (pix[i, 1] - pix[el, 1])
    assert measured == pytest.approx(corrected_rhs, rel=1e-9)
    assert abs(printed_rhs - measured) > 1e-3
    assert (pix[i, 0] - pix[j, 0]) / (pix[i, 0] - pix[el, 0]) == pytest.approx(0.0, abs=1e-12)


def test_eq21_22_and_quadrant_from_signs() -> None:
    """T_s, T_c of Eqs. 21/22 are right; tan = T_c / T_s alone loses the quadrant."""
    theta = 2.8  # cos < 0: atan(T_c / T_s) would give theta - pi
    cam = horizontal_camera(theta)
    pix = cam.project(CONFIG)
    i, j, k, m = 0, 1, 2, 4
    y = CONFIG[:, 1]
    t2, t3 = cam.translation[1], cam.translation[2]

    def jj(p):
        return (pix[i, 1] - pix[j, 1]) / (pix[i, 1] - pix[p, 1])

    def num(p):
        return (1 - jj(p)) * y[i] - y[j] - jj(p) * t2

    def den(p):
        return y[i] - y[j] + jj(p) * (y[p] - y[i])

    t_s = CONFIG[k, 0] * num(k) / den(k)
    t_c = -CONFIG[m, 2] * num(m) / den(m)
    assert t_s == pytest.approx(t3 / math.sin(theta), rel=1e-9)
    assert t_c == pytest.approx(t3 / math.cos(theta), rel=1e-9)
    assert abs(math.atan(t_c / t_s) - theta) > 3.0
    (est,) = solve_rotation_y(CONFIG, pix)
    assert math.atan2(est.rotation[0, 2], est.rotation[0, 0]) == pytest.approx(theta, abs=1e-9)


def test_eq23_t1_from_a_general_triplet() -> None:
    theta = -0.9
    cam = horizontal_camera(theta)
    pix = cam.project(CONFIG)
    i, j, k = 2, 4, 5
    k_ijk = (pix[i, 0] - pix[j, 0]) / (pix[i, 0] - pix[k, 0])
    t1 = t1_eq23(theta, cam.translation[2], k_ijk, CONFIG[i], CONFIG[j], CONFIG[k])
    assert t1 == pytest.approx(cam.translation[0], abs=1e-9)


def test_rotation_y_refusals_name_the_configuration() -> None:
    cam = horizontal_camera(0.6)
    moved = CONFIG + (0.1, 0.0, 0.05)  # nothing on the axes any more
    with pytest.raises(DegenerateConfigurationError, match='two landmarks on the world Y axis'):
        solve_rotation_y(moved, cam.project(moved))
    roles = {'y_axis': [0, 1], 'xy_plane': [2, 3], 'yz_plane': [5]}  # 5 is not on Y Z
    with pytest.raises(DegenerateConfigurationError, match='not on the Y Z plane'):
        solve_rotation_y(CONFIG, cam.project(CONFIG), roles=roles)
    facing = horizontal_camera(0.0)
    with pytest.raises(DegenerateConfigurationError, match='sin theta'):
        solve_rotation_y(CONFIG, facing.project(CONFIG))
