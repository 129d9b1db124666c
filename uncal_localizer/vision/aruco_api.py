"""
OpenCV's ``cv2.aruco`` across the versions a robot may have: 4.6 (Ubuntu 24.04 apt) to 5.x.

OpenCV 4.7 moved ArUco detection into objects (``ArucoDetector``, ``DetectorParameters()``,
``generateImageMarker``, ``CharucoBoard((w, h), ...)``); 4.6 has free functions
(``detectMarkers``, ``DetectorParameters_create``, ``drawMarker``, ``CharucoBoard_create``).
Each helper here picks whichever the installed OpenCV has, by looking for the attribute
(feature detection, never a version number), so a build with either API works.
"""

from dataclasses import dataclass
from typing import Any, Tuple

import cv2
import numpy as np

__all__ = ['charuco_board', 'CharucoCorners', 'detect_charuco', 'detector_parameters',
           'MarkerDetector', 'marker_image', 'predefined_dictionary']


def predefined_dictionary(dictionary_id: int) -> Any:
    """Return the cv2.aruco dictionary of constant ``dictionary_id`` (cv2.aruco.DICT_*)."""
    if hasattr(cv2.aruco, 'getPredefinedDictionary'):
        return cv2.aruco.getPredefinedDictionary(int(dictionary_id))
    return cv2.aruco.Dictionary_get(int(dictionary_id))


def detector_parameters() -> Any:
    """Return a fresh cv2.aruco detector parameter object with OpenCV's defaults."""
    if hasattr(cv2.aruco, 'DetectorParameters_create'):
        return cv2.aruco.DetectorParameters_create()
    return cv2.aruco.DetectorParameters()


def marker_image(dictionary: Any, marker_id: int, side_px: int,
                 border_bits: int = 1) -> np.ndarray:
    """Return OpenCV's own uint8 (side_px, side_px) image of marker ``marker_id``."""
    if hasattr(cv2.aruco, 'generateImageMarker'):
        return cv2.aruco.generateImageMarker(dictionary, int(marker_id), int(side_px),
                                             borderBits=int(border_bits))
    return cv2.aruco.drawMarker(dictionary, int(marker_id), int(side_px),
                                borderBits=int(border_bits))


class MarkerDetector:
    """detectMarkers with a fixed dictionary and parameters, whichever API OpenCV has."""

    def __init__(self, dictionary: Any, parameters: Any) -> None:
        self._dictionary = dictionary
        self._parameters = parameters
        self._detector = None
        if hasattr(cv2.aruco, 'ArucoDetector'):
            self._detector = cv2.aruco.ArucoDetector(dictionary, parameters)

    def __call__(self, gray: np.ndarray) -> Tuple[Any, Any]:
        """Return OpenCV's (corners, ids) for a uint8 grey image (ids None when none)."""
        if self._detector is not None:
            corners, ids, _ = self._detector.detectMarkers(gray)
        else:
            corners, ids, _ = cv2.aruco.detectMarkers(gray, self._dictionary,
                                                      parameters=self._parameters)
        return corners, ids


def _board(squares: Tuple[int, int], square_m: float, marker_m: float, dictionary: Any) -> Any:
    """Return OpenCV's ChArUco board object; ``squares`` is (columns, rows)."""
    columns, rows = (int(n) for n in squares)
    if hasattr(cv2.aruco, 'CharucoBoard_create'):
        return cv2.aruco.CharucoBoard_create(columns, rows, float(square_m), float(marker_m),
                                             dictionary)
    return cv2.aruco.CharucoBoard((columns, rows), float(square_m), float(marker_m),
                                  dictionary)


def _board_part(board: Any, getter: str, attribute: str) -> Any:
    """Read a board property through its 4.7+ getter or its 4.6 attribute."""
    return getattr(board, getter)() if hasattr(board, getter) else getattr(board, attribute)


def charuco_board(squares: Tuple[int, int], square_m: float, marker_m: float,
                  dictionary: Any) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return a ChArUco board's marker ids (m,) and marker corners (m, 4, 3) in the board frame.

    ``squares`` is (columns, rows), as the OpenCV tutorials' ``-w`` and ``-h``. The corners
    are OpenCV's own board definition (metres, z = 0, in detectMarkers corner order), so a
    board printed by this OpenCV matches them.
    """
    board = _board(squares, square_m, marker_m, dictionary)
    ids = np.asarray(_board_part(board, 'getIds', 'ids'), dtype=np.int64).reshape(-1)
    corners = np.asarray(_board_part(board, 'getObjPoints', 'objPoints'),
                         dtype=np.float64).reshape(len(ids), 4, 3)
    return ids, corners


@dataclass(frozen=True)
class CharucoCorners:
    """The chessboard corners of a ChArUco board found in an image."""

    ids: np.ndarray
    pixels: np.ndarray
    points: np.ndarray  # (n, 3) board-frame positions, metres


def detect_charuco(gray: np.ndarray, squares: Tuple[int, int], square_m: float,
                   marker_m: float, dictionary: Any) -> CharucoCorners:
    """
    Find a ChArUco board's chessboard corners (sub-pixel, interpolated from its markers).

    OpenCV 4.7+ ``CharucoDetector.detectBoard``, or 4.6 ``detectMarkers`` +
    ``interpolateCornersCharuco``, with OpenCV's default parameters.
    """
    board = _board(squares, square_m, marker_m, dictionary)
    if hasattr(cv2.aruco, 'CharucoDetector'):
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    else:
        marker_corners, marker_ids, _ = cv2.aruco.detectMarkers(
            gray, dictionary, parameters=detector_parameters())
        corners, ids = None, None
        if marker_ids is not None and len(marker_ids):
            _, corners, ids = cv2.aruco.interpolateCornersCharuco(marker_corners, marker_ids,
                                                                  gray, board)
    if ids is None or len(ids) == 0:
        return CharucoCorners(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3)))
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    table = np.asarray(_board_part(board, 'getChessboardCorners', 'chessboardCorners'),
                       dtype=np.float64).reshape(-1, 3)
    return CharucoCorners(ids, np.asarray(corners, dtype=np.float64).reshape(-1, 2),
                          table[ids])
