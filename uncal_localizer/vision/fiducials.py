"""
Square fiducials (AprilTag, ArUco) in an image -> tag corners, centres and landmark ids.

ROS-free: OpenCV ``cv2.aruco`` (4.6 and later, through :mod:`.aruco_api`) and numpy only.
Messages are duck-typed, so a live rclpy ``sensor_msgs/msg/Image`` and a
rosbags-deserialised one both work with :func:`image_to_gray`.

Pixels are in OpenCV's convention: u right, v down, the centre of pixel (row r, column c)
at (c, r). Corners are the outer corners of the black border: top-left, top-right,
bottom-right, bottom-left *of the marker itself* (so they stay attached to the same
physical corner however the tag is rotated in the image). For AprilTag families that is
the printed tag in the official image orientation (AprilRobotics/apriltag-imgs, the
apriltag library and apriltag_msgs), which OpenCV's own order is not: OpenCV stores these
families turned by 180 degrees, and :mod:`.apriltag_orientation` measures the turn of the
installed OpenCV at construction and re-labels the corners. ArUco dictionaries keep
OpenCV's order, which is theirs. The centre is the intersection of the diagonals
(corner 1 - corner 3 and corner 2 - corner 4), which is where the tag's centre projects
under any perspective view; the corner mean is not.

Tag T gives landmarks ``10*T + k`` (see :mod:`uncal_localizer.maps.landmark_map`): k = 0 the
centre, k = 1..4 the corners in the order above.
"""

import array
from dataclasses import dataclass
import math
import numbers
from typing import Any, Iterable, Optional

import cv2
import numpy as np

from .apriltag_orientation import official_corner_order, official_quarter_turns
from .aruco_api import detector_parameters, MarkerDetector, predefined_dictionary
from ..detections.errors import MalformedMessageError
from ..detections.frame import (DetectionFrame, frame_from_candidates, require_attr,
                                require_int)
from ..detections.tag_centres import diagonal_centres
from ..maps.landmark_map import tag_landmark_ids, TAG_POINTS

DEFAULT_DICTIONARY = 'DICT_APRILTAG_36h11'
# OpenCV's default: a marker's perimeter must be at least 3 % of the image's larger side.
DEFAULT_MIN_MARKER_PERIMETER_RATE = 0.03
PIXELS_PER_CELL = 8
# sensor_msgs/Image encodings understood by image_to_gray, with their channel counts.
IMAGE_ENCODINGS = {'mono8': 1, 'bgr8': 3, 'rgb8': 3}
_GRAY_CONVERSIONS = {'bgr8': cv2.COLOR_BGR2GRAY, 'rgb8': cv2.COLOR_RGB2GRAY}
_WHERE = 'Image'
_UINT32_MAX = 2 ** 32 - 1


def dictionary_names() -> tuple:
    """Return the names of OpenCV's predefined marker dictionaries (cv2.aruco.DICT_*)."""
    return tuple(sorted(name for name in dir(cv2.aruco)
                        if name.startswith('DICT_') and isinstance(getattr(cv2.aruco, name),
                                                                   int)))


def dictionary_id(name: str) -> int:
    """Return the cv2.aruco constant of dictionary ``name``, or say which names are valid."""
    names = dictionary_names()
    if not isinstance(name, str) or name not in names:
        raise ValueError(f'unknown fiducial dictionary {name!r}; valid names: '
                         + ', '.join(names))
    return int(getattr(cv2.aruco, name))


@dataclass(frozen=True, eq=False)
class FiducialDetections:
    """
    The fiducials found in one image, sorted by tag id.

    ``ids`` int64 (n,); ``corners`` float64 (n, 4, 2): top-left, top-right, bottom-right,
    bottom-left of the marker (of the official image for AprilTag families); ``centres``
    float64 (n, 2), the diagonal intersections; ``filtered`` counts markers found but left
    out because their id was not in the detector's ``tag_ids``. Arrays are read-only copies.
    """

    dictionary: str
    ids: np.ndarray
    corners: np.ndarray
    centres: np.ndarray
    filtered: int = 0

    def __post_init__(self) -> None:
        """Check shapes and freeze the arrays."""
        ids = np.asarray(self.ids).reshape(-1)
        if ids.size and ids.dtype.kind not in 'iu':
            raise ValueError(f'ids must be integers; got dtype {ids.dtype}')
        ids = ids.astype(np.int64)
        n = len(ids)
        corners = np.asarray(self.corners, dtype=np.float64).reshape(n, 4, 2)
        centres = np.asarray(self.centres, dtype=np.float64).reshape(n, 2)
        if not isinstance(self.filtered, numbers.Integral) or self.filtered < 0:
            raise ValueError(f'filtered must be an integer >= 0; got {self.filtered!r}')
        for name, value in (('ids', ids), ('corners', corners), ('centres', centres)):
            value = np.array(value, copy=True, order='C')
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, 'filtered', int(self.filtered))

    def __len__(self) -> int:
        """Return the number of fiducials found."""
        return len(self.ids)


class FiducialDetector:
    """
    A configured cv2.aruco marker detector; build once, call :meth:`detect` per image.

    ``refine_corners`` turns on OpenCV's sub-pixel corner refinement (CORNER_REFINE_SUBPIX;
    without it corners are contour vertices, good to about a pixel).
    ``min_marker_perimeter_rate`` (0 < rate <= 4): smallest marker perimeter as a fraction
    of the image's larger side. ``tag_ids``: keep only these ids (None: all).
    ``corner_order`` holds, for corner k of the result, the index of OpenCV's corner (the
    identity for ArUco dictionaries; for AprilTag families measured on this OpenCV:
    ``quarter_turns`` from OpenCV's marker image to the official one).
    """

    def __init__(self, dictionary: str = DEFAULT_DICTIONARY, *, refine_corners: bool = True,
                 min_marker_perimeter_rate: float = DEFAULT_MIN_MARKER_PERIMETER_RATE,
                 tag_ids: Optional[Iterable[int]] = None):
        self.dictionary = dictionary
        marker_dictionary = predefined_dictionary(dictionary_id(dictionary))
        self.dictionary_size = int(marker_dictionary.bytesList.shape[0])
        self.tag_ids = _tag_id_set(tag_ids, dictionary, self.dictionary_size)
        rate = min_marker_perimeter_rate
        if (isinstance(rate, bool) or not isinstance(rate, numbers.Real)
                or not math.isfinite(rate) or not 0.0 < rate <= 4.0):
            raise ValueError(f'min_marker_perimeter_rate must be in (0, 4]; got {rate!r}')
        if not isinstance(refine_corners, (bool, np.bool_)):
            raise ValueError(f'refine_corners must be a bool; got {refine_corners!r}')
        parameters = detector_parameters()
        parameters.minMarkerPerimeterRate = float(rate)
        # Cells are read from a canonical image of this many pixels per cell. OpenCV 4.6's
        # default, 4, misreads small distant tags (none found in the FRC photo
        # GeneralField3.jpg); 8 reads them on 4.6 and on 5.x.
        parameters.perspectiveRemovePixelPerCell = PIXELS_PER_CELL
        parameters.cornerRefinementMethod = (cv2.aruco.CORNER_REFINE_SUBPIX if refine_corners
                                             else cv2.aruco.CORNER_REFINE_NONE)
        self.quarter_turns = official_quarter_turns(dictionary, marker_dictionary)
        self.corner_order = official_corner_order(self.quarter_turns)
        self._detector = MarkerDetector(marker_dictionary, parameters)

    def detect(self, image: np.ndarray) -> FiducialDetections:
        """Find the markers in a uint8 (H, W) grey or (H, W, 3) BGR image."""
        gray = _as_gray(image)
        corners, ids = self._detector(gray)
        if ids is None or len(ids) == 0:
            return FiducialDetections(self.dictionary, np.zeros(0, np.int64),
                                      np.zeros((0, 4, 2)), np.zeros((0, 2)))
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        corners = np.asarray(corners, dtype=np.float64).reshape(len(ids), 4, 2)
        corners = corners[:, self.corner_order]
        filtered = 0
        if self.tag_ids is not None:
            keep = np.isin(ids, np.fromiter(self.tag_ids, np.int64, len(self.tag_ids)))
            filtered = int(np.count_nonzero(~keep))
            ids, corners = ids[keep], corners[keep]
        order = np.argsort(ids, kind='stable')
        ids, corners = ids[order], corners[order]
        return FiducialDetections(self.dictionary, ids, corners, diagonal_centres(corners),
                                  filtered)


def detect_fiducials(image: np.ndarray, dictionary: str = DEFAULT_DICTIONARY, *,
                     refine_corners: bool = True,
                     min_marker_perimeter_rate: float = DEFAULT_MIN_MARKER_PERIMETER_RATE,
                     tag_ids: Optional[Iterable[int]] = None) -> FiducialDetections:
    """
    Find the fiducials of ``dictionary`` in one image (see :class:`FiducialDetector`).

    For a stream of images build a :class:`FiducialDetector` once instead.
    """
    return FiducialDetector(dictionary, refine_corners=refine_corners,
                            min_marker_perimeter_rate=min_marker_perimeter_rate,
                            tag_ids=tag_ids).detect(image)


def to_detection_frame(detections: FiducialDetections, stamp_ns: int, frame_id: str,
                       sigma_px: Optional[float] = None) -> DetectionFrame:
    """
    Return the landmarks of ``detections``: per tag T, ids 10*T + k with k = 0 the centre.

    ``sigma_px`` (> 0) is given to every point; None leaves the frame without sigmas. A
    tag id seen twice in one image drops all ten points as duplicates (which one is the
    real tag is unknowable); markers filtered out by ``tag_ids`` count as
    ``dropped_filtered`` (five points each).
    """
    n = len(detections)
    ids = tag_landmark_ids(detections.ids).reshape(-1)
    pixels = np.concatenate((detections.centres[:, None, :], detections.corners), axis=1)
    sigmas = None
    if sigma_px is not None:
        if (isinstance(sigma_px, bool) or not isinstance(sigma_px, numbers.Real)
                or not math.isfinite(sigma_px) or sigma_px <= 0.0):
            raise ValueError(f'sigma_px must be a finite number > 0 or None; got {sigma_px!r}')
        sigmas = np.full(n * TAG_POINTS, float(sigma_px))
    return frame_from_candidates(stamp_ns, frame_id, ids, pixels.reshape(-1, 2), sigmas,
                                 dropped_filtered=TAG_POINTS * detections.filtered)


def image_to_gray(msg: Any) -> np.ndarray:
    """
    Return a sensor_msgs/Image (mono8, bgr8 or rgb8) as a uint8 (height, width) grey image.

    Honours ``step`` (row padding); ``is_bigendian`` does not matter for 8-bit data. A
    mono8 result may be a read-only view of ``msg.data`` (no copy). Raise
    MalformedMessageError for another encoding, an empty image, ``step`` shorter than a
    row or ``data`` whose length is not ``height * step``.
    """
    encoding = require_attr(msg, 'encoding', _WHERE)
    if encoding not in IMAGE_ENCODINGS:
        raise MalformedMessageError(
            f'unsupported image encoding {encoding!r}; supported: '
            + ', '.join(IMAGE_ENCODINGS) + ' (convert others upstream, e.g. image_proc)')
    channels = IMAGE_ENCODINGS[encoding]
    height = require_int(require_attr(msg, 'height', _WHERE), f'{_WHERE}.height', 0,
                         _UINT32_MAX)
    width = require_int(require_attr(msg, 'width', _WHERE), f'{_WHERE}.width', 0,
                        _UINT32_MAX)
    step = require_int(require_attr(msg, 'step', _WHERE), f'{_WHERE}.step', 0, _UINT32_MAX)
    if height == 0 or width == 0:
        raise MalformedMessageError(f'image is empty ({width}x{height})')
    row = width * channels
    if step < row:
        raise MalformedMessageError(
            f'step {step} < width*channels {width}*{channels} = {row} for {encoding}')
    data = _byte_array(require_attr(msg, 'data', _WHERE))
    if len(data) != height * step:
        raise MalformedMessageError(
            f'data length {len(data)} != height*step {height}*{step} = {height * step}')
    pixels = data.reshape(height, step)[:, :row]
    if channels == 1:
        return np.ascontiguousarray(pixels)
    colour = np.ascontiguousarray(pixels).reshape(height, width, channels)
    return cv2.cvtColor(colour, _GRAY_CONVERSIONS[encoding])


def _as_gray(image: Any) -> np.ndarray:
    """Return a contiguous uint8 (H, W) view or conversion of a grey or BGR image."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError('image must be a uint8 numpy array; got '
                         + (f'dtype {image.dtype}' if isinstance(image, np.ndarray)
                            else type(image).__name__))
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
    else:
        raise ValueError(f'image must have shape (H, W) or (H, W, 3) (BGR); got {image.shape}')
    if gray.shape[0] == 0 or gray.shape[1] == 0:
        raise ValueError(f'image is empty: shape {image.shape}')
    return np.ascontiguousarray(gray)


def _tag_id_set(tag_ids: Optional[Iterable[int]], dictionary: str,
                size: int) -> Optional[frozenset]:
    """Validate the wanted tag ids against the dictionary; None or empty means all."""
    if tag_ids is None:
        return None
    wanted = []
    for value in tag_ids:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ValueError(f'tag id {value!r} is not an integer')
        if not 0 <= value < size:
            raise ValueError(f'tag id {value} is not in {dictionary} (ids 0..{size - 1})')
        wanted.append(int(value))
    return frozenset(wanted) if wanted else None


def _byte_array(data: Any) -> np.ndarray:
    """Return image ``data`` (bytes, array.array('B'), list or uint8 array) as 1-D uint8."""
    if isinstance(data, (bytes, bytearray, memoryview)) or (
            isinstance(data, array.array) and data.itemsize == 1):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        values = np.asarray(data)
    except (TypeError, ValueError) as error:
        raise MalformedMessageError(f'{_WHERE}.data is not a byte sequence: {error}') from None
    if values.ndim == 1 and values.dtype == np.uint8:
        return values
    if values.ndim == 1 and values.size == 0:
        return np.zeros(0, dtype=np.uint8)
    if values.ndim == 1 and values.dtype.kind in 'iu' and values.min() >= 0 \
            and values.max() <= 255:
        return values.astype(np.uint8)
    raise MalformedMessageError(f'{_WHERE}.data must be a sequence of bytes (uint8); got '
                                f'{values.dtype} values of shape {values.shape}')
