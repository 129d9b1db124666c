"""
OpenCV's ChArUco tutorial photos: the board found on real images, against its calibration.

Reads ../shared/data/photos/charuco (skips when absent): a 5 x 7 board, squares 0.04 m,
markers 0.02 m, DICT_6X6_250, and tutorial_camera_charuco.yml, a calibration made from
img_00-03 (fx 452.5, fy 456.8, principal point 38 px below the centre, strong distortion).
"""

from pathlib import Path

import cv2
import numpy as np
import pytest
from uncal_localizer import solve_pose
from uncal_localizer.datasets.calibration import load_opencv_calibration
from uncal_localizer.vision.aruco_api import charuco_board, detect_charuco, predefined_dictionary
from uncal_localizer.vision.fiducials import detect_fiducials, dictionary_id

ROOT = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'photos' / 'charuco'
pytestmark = pytest.mark.skipif(not ROOT.is_dir(), reason=f'ChArUco photos absent: {ROOT}')
BOARD = ((5, 7), 0.04, 0.02)
DICTIONARY = 'DICT_6X6_250'
CALIBRATION_VIEWS = ('img_00', 'img_01', 'img_02', 'img_03')
# The calibration's own average reprojection error is 0.18 px on these corners; sub-pixel
# chessboard corners are good to about that, so it is the pixel sigma here.
SIGMA_PX = 0.2


def gray(name: str) -> np.ndarray:
    return cv2.imread(str(ROOT / f'{name}.jpg'), cv2.IMREAD_GRAYSCALE)


@pytest.fixture(scope='module')
def calibration():
    return load_opencv_calibration(ROOT / 'tutorial_camera_charuco.yml')


@pytest.fixture(scope='module')
def dictionary():
    return predefined_dictionary(dictionary_id(DICTIONARY))


@pytest.mark.parametrize('name, markers', [(n, 17) for n in CALIBRATION_VIEWS]
                         + [('chocclusion_original', 13)])
def test_board_markers_found_and_they_fit_the_board(name, markers, dictionary):
    """
    Every visible marker, each corner on the board's plane (homography residual < 1 px).

    Contour corners (each good to about a pixel, so 1.5 px RMS in 2-D): OpenCV 4.6's
    sub-pixel window (5 px, not relative to the marker as from 4.8) drifts to the
    chessboard corners next to these 20 px markers. OpenCV 4.6 misses one marker of img_02.
    """
    ids, corners = charuco_board(*BOARD, dictionary)
    found = detect_fiducials(gray(name), DICTIONARY, refine_corners=False)
    assert markers - 1 <= len(found) <= markers
    assert set(found.ids.tolist()) <= set(ids.tolist())
    board = np.concatenate([corners[ids.tolist().index(i), :, :2] for i in found.ids])
    pixels = found.corners.reshape(-1, 2)
    homography, _ = cv2.findHomography(board, pixels)
    mapped = cv2.perspectiveTransform(board.reshape(-1, 1, 2), homography).reshape(-1, 2)
    assert np.sqrt(np.mean(np.sum((mapped - pixels) ** 2, axis=1))) < 1.5


@pytest.mark.parametrize('name', CALIBRATION_VIEWS)
def test_calibration_reprojects_the_detected_board(name, calibration, dictionary):
    """The provided calibration fits our chessboard corners as well as it says (0.18 px)."""
    corners = detect_charuco(gray(name), *BOARD, dictionary)
    assert len(corners.ids) >= 20  # of the (5 - 1) x (7 - 1) = 24 (4.6 misses 2 in img_02)
    ok, rvec, tvec = cv2.solvePnP(corners.points, corners.pixels, calibration.camera_matrix,
                                  calibration.distortion)
    assert ok
    projected, _ = cv2.projectPoints(corners.points, rvec, tvec, calibration.camera_matrix,
                                     calibration.distortion)
    rms = np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - corners.pixels) ** 2, axis=1)))
    assert rms < 2.0 * SIGMA_PX, rms


def _focal_estimate(name, calibration, dictionary, principal_point=None):
    corners = detect_charuco(gray(name), *BOARD, dictionary)
    return solve_pose(corners.points, corners.pixels, model='focal',
                      image_size=calibration.image_size, principal_point=principal_point,
                      sigmas=np.full(len(corners.ids), SIGMA_PX),
                      rng=np.random.default_rng(0))


@pytest.mark.parametrize('name', CALIBRATION_VIEWS)
def test_uncalibrated_focal_fits_as_well_whatever_the_principal_point(
        name, calibration, dictionary):
    """
    One view of a plane: model focal fits to the pixel noise with either principal point.

    The image centre (38 px above the calibrated point) and the calibrated point both
    leave residuals at the calibration's own level, with focal lengths far apart: the
    pixels of one planar view cannot tell the principal point (issue #16 part 3).
    """
    centred = _focal_estimate(name, calibration, dictionary)
    given = _focal_estimate(name, calibration, dictionary,
                            (calibration.intrinsics.u0, calibration.intrinsics.v0))
    for estimate in (centred, given):
        assert estimate.rms_px < 2.0 * SIGMA_PX and estimate.inliers.all()
    std = np.hypot(np.sqrt(centred.intrinsics_covariance[0, 0]),
                   np.sqrt(given.intrinsics_covariance[0, 0]))
    assert abs(centred.intrinsics.fx - given.intrinsics.fx) > 5.0 * std


@pytest.mark.xfail(strict=True, reason='issue #16 part 3: model focal with the principal point '
                   'at the image centre is confidently wrong on one plane (f 13-15 % long, '
                   'claimed +-1 %); it must test or learn the principal point or hold back')
@pytest.mark.parametrize('name', CALIBRATION_VIEWS)
def test_uncalibrated_focal_covariance_covers_the_calibration(name, calibration, dictionary):
    estimate = _focal_estimate(name, calibration, dictionary)
    reference = 0.5 * (calibration.intrinsics.fx + calibration.intrinsics.fy)
    std = np.sqrt(estimate.intrinsics_covariance[0, 0])
    assert abs(estimate.intrinsics.fx - reference) < 3.0 * std
