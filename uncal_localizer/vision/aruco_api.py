"""
OpenCV's ``cv2.aruco`` across the versions a robot may have: 4.6 (Ubuntu 24.04 apt) to 5.x.

OpenCV 4.7 moved ArUco detection into objects (``ArucoDetector``, ``DetectorParameters()``,
``generateImageMarker``, ``CharucoBoard((w, h), ...)``); 4.6 has free functions
(``detectMarkers``, ``DetectorParameters_create``, ``drawMarker``, ``CharucoBoard_create``).
Each helper here picks whichever the installed OpenCV has, by looking for the attribute
(feature detection, never a version number), so a build with either API works.
"""

from typing import Any, Tuple

import cv2
import numpy as np

__all__ = ['charuco_board', 'detector_parameters', 'MarkerDetector', 'marker_image',
           'predefined_dictionary']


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


def charuco_board(squares: Tuple[int, int], square_m: float, marker_m: float,
                  dictionary: Any) -> Tuple[np.ndarray, np.ndarray]:
    """
    Return a ChArUco board's marker ids (m,) and marker corners (m, 4, 3) in the board frame.

    ``squares`` is (columns, rows), as the OpenCV tutorials' ``-w`` and ``-h``. The corners
    are OpenCV's own board definition (metres, z = 0, in detectMarkers corner order), so a
    board printed by this OpenCV matches them.
    """
    columns, rows = (int(n) for n in squares)
    if hasattr(cv2.aruco, 'CharucoBoard_create'):
        board = cv2.aruco.CharucoBoard_create(columns, rows, float(square_m), float(marker_m),
                                              dictionary)
        ids, corners = board.ids, board.objPoints
    else:
        board = cv2.aruco.CharucoBoard((columns, rows), float(square_m), float(marker_m),
                                       dictionary)
        ids, corners = board.getIds(), board.getObjPoints()
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    corners = np.asarray(corners, dtype=np.float64).reshape(len(ids), 4, 3)
    return ids, corners
