"""Fiducial detection on rendered official tags: ids, sub-pixel corners, centres, corner ids."""

import array
from types import SimpleNamespace

import cv2
import numpy as np
import official_tags
from official_tags import FAMILIES, needs_official_tags, official_bits, official_tag
import pytest
from scipy.spatial.transform import Rotation
from uncal_localizer.detections.errors import MalformedMessageError
from uncal_localizer.maps.landmark_map import TagDefinition
from uncal_localizer.vision import apriltag_orientation
from uncal_localizer.vision.apriltag_orientation import (OFFICIAL_CODES, official_image,
                                                         official_quarter_turns,
                                                         OrientationError)
from uncal_localizer.vision.aruco_api import marker_image, predefined_dictionary
from uncal_localizer.vision.fiducials import (DEFAULT_DICTIONARY, detect_fiducials,
                                              diagonal_centres, dictionary_id,
                                              dictionary_names, FiducialDetector,
                                              image_to_gray, to_detection_frame)

MARKER_PX = 168  # a multiple of 8, 7 and 6 cells (36h11, 25h9, 16h5 with their borders)
CORNER_TOLERANCE_PX = 1.0
TYPICAL_CORNER_PX = 0.5


def marker(tag_id: int, side: int = MARKER_PX, family: str = 'tag36h11') -> np.ndarray:
    """Return the official (printed) image of a tag, upright."""
    return official_tag(family, tag_id, side)


def canvas_with_markers(placements: dict, shape=(600, 800), side: int = MARKER_PX,
                        render=marker) -> tuple:
    """
    Paste markers (id -> top-left column, row) on a white canvas.

    Return the canvas and {id: (4, 2) true outer corners: top-left, top-right, bottom-right,
    bottom-left of the upright image}: a marker covering pixels c..c+side-1 has its edge at
    c - 0.5 in OpenCV's pixel-centre coordinates.
    """
    canvas = np.full(shape, 255, np.uint8)
    truth = {}
    for tag_id, (col, row) in placements.items():
        canvas[row:row + side, col:col + side] = render(tag_id, side)
        x0, y0, x1, y1 = col - 0.5, row - 0.5, col + side - 0.5, row + side - 0.5
        truth[tag_id] = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return canvas, truth


def apply_homography(homography: np.ndarray, points: np.ndarray) -> np.ndarray:
    mapped = np.column_stack((points, np.ones(len(points)))) @ homography.T
    return mapped[:, :2] / mapped[:, 2:]


def _turn(degrees: float, shape=(600, 800)) -> np.ndarray:
    """Return the in-plane rotation of the whole image about its centre (pixel centres)."""
    cx, cy = (shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    to_centre = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    back = np.array([[1.0, 0.0, cx], [0.0, 1.0, cy], [0.0, 0.0, 1.0]])
    return back @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ to_centre


PLACEMENTS = {0: (60, 60), 17: (320, 80), 586: (560, 60), 42: (120, 340), 300: (430, 360)}
HOMOGRAPHIES = {
    'identity': np.eye(3),
    'similarity': np.array([[0.8, -0.3, 120.0], [0.3, 0.8, -60.0], [0.0, 0.0, 1.0]]),
    'perspective': np.array([[0.9, 0.12, 40.0], [-0.08, 0.95, 30.0], [4e-4, 2e-4, 1.0]]),
    'strong_perspective': np.array([[1.0, 0.1, 20.0], [0.0, 1.0, 40.0], [6e-4, 2e-4, 1.0]]),
}
# In-plane turns of the whole picture (a tag upside down, on its side, tilted), and a
# turned perspective view: every corner must keep its id.
VIEW_SHAPE = (900, 900)  # square, tags within the inscribed circle: any turn keeps them in
VIEWS = {
    'upright': np.eye(3),
    'turned_90': _turn(90.0, VIEW_SHAPE),
    'turned_180': _turn(180.0, VIEW_SHAPE),
    'turned_270': _turn(270.0, VIEW_SHAPE),
    'turned_35': _turn(35.0, VIEW_SHAPE),
    'perspective': HOMOGRAPHIES['perspective'],
    'turned_160_perspective': HOMOGRAPHIES['strong_perspective'] @ _turn(160.0, VIEW_SHAPE),
}
FAMILY_PLACEMENTS = {  # a few ids per family, spread over its range
    'tag36h11': {0: (190, 190), 1: (400, 170), 586: (610, 230), 137: (230, 450),
                 400: (470, 540)},
    'tag25h9': {0: (190, 190), 7: (400, 170), 34: (610, 230), 20: (330, 470)},
    'tag16h5': {0: (190, 190), 3: (400, 170), 29: (610, 230), 15: (330, 470)},
}


@pytest.fixture(scope='module')
def warped_scenes() -> dict:
    if not official_tags.PRESENT:
        pytest.skip(f'official AprilTag images absent: {official_tags.ROOT}')
    canvas, truth = canvas_with_markers(PLACEMENTS)
    scenes = {}
    for name, homography in HOMOGRAPHIES.items():
        image = cv2.warpPerspective(canvas, homography, (canvas.shape[1], canvas.shape[0]),
                                    flags=cv2.INTER_LINEAR, borderValue=255)
        scenes[name] = (image, {i: apply_homography(homography, c) for i, c in truth.items()})
    return scenes


@needs_official_tags
@pytest.mark.parametrize('family', sorted(FAMILIES))
def test_embedded_codes_are_the_official_images(family):
    """The code words the detector compares OpenCV with are the official tags' bits."""
    bits, codes = OFFICIAL_CODES[FAMILIES[family][1]]
    for tag_id, code in enumerate(codes):
        assert np.array_equal(official_image(bits, code), official_bits(family, tag_id))


@needs_official_tags
@pytest.mark.parametrize('family', sorted(FAMILIES))
def test_measured_turn_holds_for_every_tag_of_the_family(family):
    """The turn measured on tags 0 and 1 is OpenCV's turn for every official image."""
    _, name, count = FAMILIES[family]
    dictionary = predefined_dictionary(dictionary_id(name))
    turns = official_quarter_turns(name, dictionary)
    side = official_bits(family, 0).shape[0]
    for tag_id in range(count):
        opencv = marker_image(dictionary, tag_id, side)
        assert np.array_equal(np.rot90(opencv, turns), official_bits(family, tag_id)), tag_id


def test_a_future_opencv_with_official_markers_needs_no_relabelling(monkeypatch):
    """Decided from what OpenCV renders, not its version: official markers give turn 0."""
    bits, codes = OFFICIAL_CODES['DICT_APRILTAG_36h11']
    monkeypatch.setattr(apriltag_orientation, 'marker_image',
                        lambda dictionary, tag_id, side: official_image(bits, codes[tag_id]))
    assert official_quarter_turns('DICT_APRILTAG_36h11', None) == 0
    assert FiducialDetector().corner_order.tolist() == [0, 1, 2, 3]
    monkeypatch.setattr(apriltag_orientation, 'marker_image',
                        lambda dictionary, tag_id, side: np.rot90(
                            official_image(bits, codes[tag_id]), -1))
    assert official_quarter_turns('DICT_APRILTAG_36h11', None) == 1
    assert FiducialDetector().corner_order.tolist() == [1, 2, 3, 0]


def test_markers_that_are_no_rotation_of_the_official_ones_are_refused(monkeypatch):
    bits, codes = OFFICIAL_CODES['DICT_APRILTAG_36h11']
    monkeypatch.setattr(apriltag_orientation, 'marker_image',
                        lambda dictionary, tag_id, side: official_image(bits, codes[tag_id])[
                            :, ::-1].copy())
    with pytest.raises(OrientationError, match='no rotation of the official AprilTag'):
        FiducialDetector()


@needs_official_tags
@pytest.mark.parametrize('view', sorted(VIEWS))
@pytest.mark.parametrize('family', sorted(FAMILY_PLACEMENTS))
def test_every_corner_of_an_official_tag_gets_its_official_id(family, view):
    """
    Corner k of a printed tag is landmark 10*T + k however the tag is turned or viewed.

    k = 1..4: top-left, top-right, bottom-right, bottom-left of the official image, the
    convention of the map's tags.* and the apriltag_msgs adapter. Under a half turn the
    wrong (OpenCV) order would put every corner on the diagonally opposite one.
    """
    placements = FAMILY_PLACEMENTS[family]
    canvas, truth = canvas_with_markers(
        placements, VIEW_SHAPE, render=lambda tag_id, side: official_tag(family, tag_id, side))
    homography = VIEWS[view]
    image = cv2.warpPerspective(canvas, homography, (canvas.shape[1], canvas.shape[0]),
                                flags=cv2.INTER_LINEAR, borderValue=255)
    found = detect_fiducials(image, FAMILIES[family][1])
    assert found.ids.tolist() == sorted(placements)
    frame = to_detection_frame(found, 0, 'cam')
    expected = {}
    for tag_id, corners in truth.items():
        projected = apply_homography(homography, corners)
        expected.update({10 * tag_id + k + 1: projected[k] for k in range(4)})
    pixels = dict(zip(frame.ids.tolist(), frame.pixels))
    for landmark, where in expected.items():
        error = np.linalg.norm(pixels[landmark] - where)
        assert error < CORNER_TOLERANCE_PX, (landmark, error)


@pytest.mark.parametrize('name', sorted(HOMOGRAPHIES))
def test_warped_markers_give_ids_and_subpixel_corners(warped_scenes, name):
    image, truth = warped_scenes[name]
    found = detect_fiducials(image)
    assert found.ids.tolist() == sorted(PLACEMENTS)
    assert found.corners.shape == (len(PLACEMENTS), 4, 2)
    errors = np.concatenate([np.linalg.norm(corners - truth[int(i)], axis=1)
                             for i, corners in zip(found.ids, found.corners)])
    assert errors.max() < CORNER_TOLERANCE_PX, errors
    assert np.median(errors) < TYPICAL_CORNER_PX, errors
    for tag_id, centre in zip(found.ids, found.centres):
        true_centre = diagonal_centres(truth[int(tag_id)][None])[0]
        assert np.linalg.norm(centre - true_centre) < CORNER_TOLERANCE_PX


def test_centre_is_the_projected_centre_not_the_corner_mean(warped_scenes):
    """Under strong perspective the corner mean misses the tag centre; the diagonals do not."""
    homography = HOMOGRAPHIES['strong_perspective']
    image, _ = warped_scenes['strong_perspective']
    found = detect_fiducials(image)
    for tag_id, centre, corners in zip(found.ids, found.centres, found.corners):
        col, row = PLACEMENTS[int(tag_id)]
        middle = np.array([[col + (MARKER_PX - 1) / 2.0, row + (MARKER_PX - 1) / 2.0]])
        true_centre = apply_homography(homography, middle)[0]
        assert np.linalg.norm(centre - true_centre) < 0.5
        if int(tag_id) == 586:  # the most foreshortened marker
            assert np.linalg.norm(corners.mean(axis=0) - true_centre) > 1.0


def test_diagonal_centre_is_exact_for_a_projected_square():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    homography = np.array([[200.0, 30.0, 50.0], [-10.0, 180.0, 40.0], [0.4, 0.3, 1.0]])
    projected = apply_homography(homography, square)
    centre = apply_homography(homography, np.array([[0.5, 0.5]]))[0]
    assert np.allclose(diagonal_centres(projected[None])[0], centre, atol=1e-9)


def test_without_refinement_ids_and_pixel_level_corners(warped_scenes):
    image, truth = warped_scenes['perspective']
    found = detect_fiducials(image, refine_corners=False)
    assert found.ids.tolist() == sorted(PLACEMENTS)
    for tag_id, corners in zip(found.ids, found.corners):
        assert np.linalg.norm(corners - truth[int(tag_id)], axis=1).max() < 2.5


def test_colour_image_and_aruco_dictionary_keep_opencvs_corner_order():
    """Keep OpenCV's order for ArUco: its generator's image is the upright ArUco marker."""
    dictionary = predefined_dictionary(dictionary_id('DICT_4X4_50'))
    canvas, truth = canvas_with_markers(
        {3: (50, 50), 49: (300, 200)}, shape=(480, 640), side=120,
        render=lambda tag_id, side: marker_image(dictionary, tag_id, side))
    bgr = cv2.cvtColor(canvas, cv2.COLOR_GRAY2BGR)
    found = detect_fiducials(bgr, 'DICT_4X4_50')
    assert found.ids.tolist() == [3, 49]
    assert np.abs(found.corners[0] - truth[3]).max() < CORNER_TOLERANCE_PX
    assert np.abs(found.corners[1] - truth[49]).max() < CORNER_TOLERANCE_PX
    assert FiducialDetector('DICT_4X4_50').corner_order.tolist() == [0, 1, 2, 3]
    assert len(detect_fiducials(bgr)) == 0, 'an AprilTag detector must not read 4x4 markers'


def test_tag_ids_filter_and_landmark_ids(warped_scenes):
    image, _ = warped_scenes['identity']
    detector = FiducialDetector(tag_ids=[17, 42, 5])
    found = detector.detect(image)
    assert found.ids.tolist() == [17, 42]
    assert found.filtered == 3
    frame = to_detection_frame(found, 1_500_000_000, 'camera_optical')
    assert frame.ids.tolist() == [170, 171, 172, 173, 174, 420, 421, 422, 423, 424]
    assert frame.stamp_ns == 1_500_000_000 and frame.frame_id == 'camera_optical'
    assert frame.sigmas is None
    assert frame.dropped_filtered == 15
    pixels = frame.pixels.reshape(2, 5, 2)
    assert np.array_equal(pixels[:, 0], found.centres)
    assert np.array_equal(pixels[:, 1:], found.corners)
    with_sigma = to_detection_frame(found, 0, 'cam', sigma_px=0.7)
    assert np.array_equal(with_sigma.sigmas, np.full(10, 0.7))


@pytest.mark.parametrize('sigma', [0.0, -1.0, float('nan'), float('inf'), True])
def test_bad_sigma_refused(warped_scenes, sigma):
    found = detect_fiducials(warped_scenes['identity'][0])
    with pytest.raises(ValueError, match='sigma_px'):
        to_detection_frame(found, 0, 'cam', sigma_px=sigma)


@needs_official_tags
def test_the_same_tag_twice_drops_both_copies():
    canvas, _ = canvas_with_markers({7: (40, 40), 8: (600, 40)})
    canvas[300:300 + MARKER_PX, 300:300 + MARKER_PX] = marker(7)
    found = detect_fiducials(canvas)
    assert found.ids.tolist() == [7, 7, 8]
    frame = to_detection_frame(found, 0, 'cam')
    assert frame.ids.tolist() == [80, 81, 82, 83, 84]
    assert frame.dropped_duplicate == 10
    assert frame.duplicate_ids == (70, 71, 72, 73, 74)


def test_empty_image_area_gives_empty_detections():
    found = detect_fiducials(np.full((120, 160), 255, np.uint8))
    assert len(found) == 0 and found.corners.shape == (0, 4, 2)
    frame = to_detection_frame(found, 0, 'cam', sigma_px=1.0)
    assert len(frame) == 0 and frame.sigmas.shape == (0,)


def test_unknown_dictionary_lists_valid_names():
    with pytest.raises(ValueError, match='unknown fiducial dictionary') as error:
        detect_fiducials(np.zeros((10, 10), np.uint8), 'DICT_APRILTAG_36H12')
    assert DEFAULT_DICTIONARY in str(error.value) and 'DICT_4X4_50' in str(error.value)
    assert DEFAULT_DICTIONARY in dictionary_names()


@pytest.mark.parametrize('kwargs, match', [
    ({'tag_ids': [587]}, r'not in DICT_APRILTAG_36h11 \(ids 0..586\)'),
    ({'tag_ids': [-1]}, 'not in'),
    ({'tag_ids': [1.5]}, 'not an integer'),
    ({'min_marker_perimeter_rate': 0.0}, 'min_marker_perimeter_rate'),
    ({'min_marker_perimeter_rate': float('nan')}, 'min_marker_perimeter_rate'),
    ({'refine_corners': 'yes'}, 'refine_corners'),
])
def test_bad_detector_settings_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FiducialDetector(**kwargs)


@pytest.mark.parametrize('image', [np.zeros((10, 10), np.float32), np.zeros((10, 10, 4), np.uint8),
                                   np.zeros((0, 10), np.uint8), [[0, 1], [2, 3]]])
def test_bad_images_refused(image):
    with pytest.raises(ValueError, match='image'):
        detect_fiducials(image)


# --- sensor_msgs/Image conversion (duck-typed messages) ---------------------------------


def image_msg(pixels: np.ndarray, encoding: str, padding: int = 0, data_type=bytes):
    height, width = pixels.shape[:2]
    row = pixels.reshape(height, -1)
    padded = np.concatenate((row, np.full((height, padding), 77, np.uint8)), axis=1)
    return SimpleNamespace(height=height, width=width, encoding=encoding,
                           is_bigendian=1, step=row.shape[1] + padding,
                           data=data_type(padded.tobytes()))


@pytest.fixture(scope='module')
def colour_image() -> np.ndarray:
    rng = np.random.default_rng(5)
    return rng.integers(0, 256, (7, 11, 3), dtype=np.uint8)


@pytest.mark.parametrize('padding', [0, 5])
@pytest.mark.parametrize('data_type', [bytes, lambda b: array.array('B', b),
                                       lambda b: np.frombuffer(b, np.uint8), list])
def test_image_to_gray_encodings(colour_image, padding, data_type):
    gray = cv2.cvtColor(colour_image, cv2.COLOR_BGR2GRAY)
    mono = image_to_gray(image_msg(gray, 'mono8', padding, data_type))
    assert mono.dtype == np.uint8 and np.array_equal(mono, gray)
    bgr = image_to_gray(image_msg(colour_image, 'bgr8', padding, data_type))
    assert np.array_equal(bgr, gray)
    rgb = image_to_gray(image_msg(colour_image[:, :, ::-1].copy(), 'rgb8', padding, data_type))
    assert np.array_equal(rgb, gray)
    swapped = image_to_gray(image_msg(colour_image, 'rgb8', padding, data_type))
    assert not np.array_equal(swapped, gray), 'rgb8 must not be read as bgr8'


def test_converted_image_detects_like_the_array(warped_scenes):
    image, _ = warped_scenes['perspective']
    msg = image_msg(cv2.cvtColor(image, cv2.COLOR_GRAY2RGB), 'rgb8', padding=3)
    found = detect_fiducials(image_to_gray(msg))
    assert np.array_equal(found.corners, detect_fiducials(image).corners)


@pytest.mark.parametrize('encoding', ['bgra8', 'rgba8', 'mono16', '16UC1', '8UC3', 'yuv422',
                                      'bayer_rggb8', 'MONO8', ''])
def test_other_encodings_refused(colour_image, encoding):
    msg = image_msg(colour_image, 'bgr8')
    msg.encoding = encoding
    with pytest.raises(MalformedMessageError, match='unsupported image encoding') as error:
        image_to_gray(msg)
    assert 'mono8, bgr8, rgb8' in str(error.value)


@pytest.mark.parametrize('change, match', [
    ({'data': bytes(7 * 33 - 1)}, 'data length 230 != height\\*step'),
    ({'data': bytes(7 * 33 + 1)}, 'data length'),
    ({'step': 32}, 'step 32 < width\\*channels'),
    ({'height': 0, 'data': b''}, 'empty'),
    ({'width': -1}, 'width'),
    ({'step': 33.0}, 'step'),
    ({'data': np.zeros(231, np.float32)}, 'bytes'),
    ({'data': None}, 'bytes'),
])
def test_malformed_images_refused(colour_image, change, match):
    msg = image_msg(colour_image, 'bgr8')
    for name, value in change.items():
        setattr(msg, name, value)
    with pytest.raises(MalformedMessageError, match=match):
        image_to_gray(msg)


def test_missing_attribute_refused():
    with pytest.raises(MalformedMessageError, match='encoding'):
        image_to_gray(SimpleNamespace(height=1, width=1, step=1, data=b'\0'))


# --- end to end: landmark_map tag convention -> camera -> render -> detect --------------

IMAGE_SIZE = (800, 600)
SUPERSAMPLE = 4
K = np.array([[700.0, 0.0, 401.0], [0.0, 690.0, 297.0], [0.0, 0.0, 1.0]])


def _wall_tag(tag_id: int, position, roll_deg: float, tilt_deg: float) -> TagDefinition:
    """Put a tag on the wall y = 2.5 facing -y (toward the camera), rolled and tilted."""
    facing = np.column_stack(([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]))
    rotation = facing @ Rotation.from_euler('yz', [tilt_deg, roll_deg],
                                            degrees=True).as_matrix()
    return TagDefinition(tag_id, 0.32, np.array(position),
                         Rotation.from_matrix(rotation).as_quat())


def _camera() -> tuple:
    """World->camera rotation and camera centre: looking along +y, slightly turned."""
    optical = np.column_stack(([1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]))
    camera_to_world = Rotation.from_euler('zx', [6.0, -4.0], degrees=True).as_matrix() @ optical
    return camera_to_world.T, np.array([0.05, -0.4, 1.1])


def _project(points: np.ndarray, rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    camera = (points - centre) @ rotation.T
    assert np.all(camera[:, 2] > 0.5)
    pixels = camera @ K.T
    return pixels[:, :2] / pixels[:, 2:]


def _render(tags: list, rotation: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """
    Render the tags through the camera, 4x supersampled then area-averaged (anti-aliased).

    Marker image pixel (x, y) of an N-pixel marker of edge s lies at tag-frame
    X = (x + 0.5) s / N - s / 2, Y = s / 2 - (y + 0.5) s / N (x right, y up, z = 0), and a
    tag-plane point maps to the image by K [r1 r2 t] with r1, r2, t the tag pose in the
    camera. Output pixel u covers supersampled pixels 4u .. 4u + 3, centred at 4u + 1.5.
    """
    width, height = IMAGE_SIZE
    s = SUPERSAMPLE
    upsample = np.array([[s, 0.0, (s - 1) / 2.0], [0.0, s, (s - 1) / 2.0], [0.0, 0.0, 1.0]])
    image = np.full((height * s, width * s), 255, np.uint8)
    for tag in tags:
        pixels = marker(tag.tag_id, 8 * 40)  # the official image: its top side is tag +y
        n, size = pixels.shape[0], tag.size
        to_tag_plane = np.array([[size / n, 0.0, size / (2 * n) - size / 2],
                                 [0.0, -size / n, size / 2 - size / (2 * n)],
                                 [0.0, 0.0, 1.0]])
        tag_in_camera = rotation @ tag.rotation
        plane = np.column_stack((tag_in_camera[:, 0], tag_in_camera[:, 1],
                                 rotation @ (tag.position - centre)))
        homography = upsample @ K @ plane @ to_tag_plane
        warped = cv2.warpPerspective(pixels, homography, (width * s, height * s),
                                     flags=cv2.INTER_LINEAR, borderValue=255)
        image = np.minimum(image, warped)
    return cv2.resize(image, IMAGE_SIZE, interpolation=cv2.INTER_AREA)


@needs_official_tags
def test_detected_corner_k_is_the_map_corner_k():
    """Proves the corner order of detection matches uncal_localizer.maps.landmark_map."""
    tags = [_wall_tag(3, (-0.55, 2.5, 1.45), 0.0, 0.0),
            _wall_tag(11, (0.05, 2.5, 1.5), 90.0, 25.0),
            _wall_tag(25, (0.65, 2.5, 1.4), 180.0, -30.0),
            _wall_tag(40, (-0.4, 2.5, 0.75), -90.0, 15.0),
            _wall_tag(101, (0.5, 2.5, 0.7), 33.0, -20.0)]
    rotation, centre = _camera()
    image = _render(tags, rotation, centre)
    frame = to_detection_frame(detect_fiducials(image), 0, 'camera_optical')
    expected_ids = np.concatenate([tag.landmark_ids for tag in tags])
    assert frame.ids.tolist() == sorted(expected_ids.tolist())
    positions = np.concatenate([tag.landmark_positions for tag in tags])
    truth = dict(zip(expected_ids.tolist(), _project(positions, rotation, centre)))
    errors = np.array([np.linalg.norm(pixel - truth[int(i)])
                       for i, pixel in zip(frame.ids, frame.pixels)])
    assert errors.max() < CORNER_TOLERANCE_PX, dict(zip(frame.ids.tolist(), errors.round(3)))
    assert np.median(errors) < TYPICAL_CORNER_PX


@needs_official_tags
def test_tag_seen_from_behind_is_not_detected():
    """The printed face is on the tag's +z side: from -z a tag is mirrored and unreadable."""
    rotation, centre = _camera()
    facing_away = _wall_tag(3, (0.0, 2.5, 1.1), 0.0, 180.0)
    assert len(detect_fiducials(_render([facing_away], rotation, centre))) == 0
