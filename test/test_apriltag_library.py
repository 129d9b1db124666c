"""
The two input paths agree on every corner's landmark id.

The real AprilTag library (pupil-apriltags) through the apriltag_msgs adapter gives the
same landmark ids and pixels as the OpenCV detector. Before the detector re-labelled
OpenCV's corners, the two disagreed by half a turn on every printed tag. Renders the
official bitmaps (skips without ../shared/data/apriltag) and reads two real FRC photos
(skips without ../shared/data/photos).
"""

from types import SimpleNamespace

import cv2
import numpy as np
from official_tags import needs_official_tags, official_tag
import pytest
from uncal_localizer.datasets import frc
from uncal_localizer.detections.apriltag import decode_apriltag
from uncal_localizer.vision.fiducials import detect_fiducials, to_detection_frame

pupil_apriltags = pytest.importorskip('pupil_apriltags')

# apriltag's centre is the homography's image of the tag centre, ours the diagonals' crossing:
# the same point; both detectors refine corners to a fraction of a pixel.
AGREEMENT_PX = 1.5


def as_message(detections) -> SimpleNamespace:
    """Return pupil-apriltags detections as a duck-typed apriltag_msgs/AprilTagDetectionArray."""
    point = SimpleNamespace
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0), frame_id='camera'),
        detections=[SimpleNamespace(
            family='tag36h11', id=int(d.tag_id), hamming=int(d.hamming), goodness=0.0,
            decision_margin=float(d.decision_margin),
            centre=point(x=float(d.center[0]), y=float(d.center[1])),
            corners=[point(x=float(c[0]), y=float(c[1])) for c in d.corners],
            homography=[0.0] * 9) for d in detections])


def assert_paths_agree(image: np.ndarray) -> int:
    library = decode_apriltag(as_message(pupil_apriltags.Detector(families='tag36h11')
                                         .detect(image)))
    ours = to_detection_frame(detect_fiducials(image), 0, 'camera')
    assert library.ids.tolist() == ours.ids.tolist()
    error = np.linalg.norm(library.pixels - ours.pixels, axis=1)
    assert error.max() < AGREEMENT_PX, dict(zip(ours.ids.tolist(), error.round(2)))
    return len(ours.ids)


def _turned(image: np.ndarray, degrees: float) -> np.ndarray:
    centre = ((image.shape[1] - 1) / 2.0, (image.shape[0] - 1) / 2.0)
    matrix = cv2.getRotationMatrix2D(centre, degrees, 1.0)
    return cv2.warpAffine(image, matrix, (image.shape[1], image.shape[0]),
                          flags=cv2.INTER_LINEAR, borderValue=255)


@needs_official_tags
@pytest.mark.parametrize('degrees', [0.0, 90.0, 180.0, 205.0])
def test_official_tags_same_ids_and_pixels_through_both_paths(degrees):
    canvas = np.full((900, 900), 255, np.uint8)
    for tag_id, (col, row) in {0: (200, 200), 42: (480, 220), 586: (300, 500)}.items():
        canvas[row:row + 168, col:col + 168] = official_tag('tag36h11', tag_id, 168)
    assert assert_paths_agree(_turned(canvas, degrees)) == 15


@pytest.mark.skipif(not (frc.default_root() / 'layout').is_dir(), reason='FRC photos absent')
@pytest.mark.parametrize('name', ['Amp_42in.jpg', 'BackAmpZone_117in.jpg'])
def test_real_photos_same_ids_and_pixels_through_both_paths(name):
    image = cv2.imread(str(frc.default_root() / name), cv2.IMREAD_GRAYSCALE)
    assert assert_paths_agree(image) >= 5
