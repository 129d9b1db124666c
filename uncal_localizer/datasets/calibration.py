"""
Camera calibrations in the files real data comes with, as references for tests; ROS-free.

PhotonVision/WPILib JSON (``cameraIntrinsics``, ``cameraExtrinsics`` = distortion,
``resolution``) and OpenCV FileStorage YAML (``camera_matrix``, ``distortion_coefficients``,
``image_width``, ``image_height``). Distortion is OpenCV's (k1, k2, p1, p2, k3).
"""

from dataclasses import dataclass
import json
from pathlib import Path
from typing import Tuple

import cv2
import numpy as np

from ..core.candidate import Intrinsics


@dataclass(frozen=True)
class Calibration:
    """An OpenCV calibration: camera matrix, distortion (k1 k2 p1 p2 k3) and image size."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    image_size: Tuple[int, int]

    @property
    def intrinsics(self) -> Intrinsics:
        """Return fx, fy, u0, v0."""
        k = self.camera_matrix
        return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Return the pixels a distortion-free camera with the same matrix would see."""
        points = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(points, self.camera_matrix, self.distortion,
                                   P=self.camera_matrix).reshape(-1, 2)


def load_calibration(path: Path) -> Calibration:
    """Read a PhotonVision/WPILib calibration JSON."""
    with open(path, encoding='utf-8') as stream:
        document = json.load(stream)
    matrix = np.array(document['cameraIntrinsics']['data'], dtype=np.float64).reshape(3, 3)
    distortion = np.array(document['cameraExtrinsics']['data'], dtype=np.float64)
    size = document['resolution']
    return Calibration(matrix, distortion, (int(size['width']), int(size['height'])))


def load_opencv_calibration(path: Path) -> Calibration:
    """Read an OpenCV FileStorage calibration (YAML or XML)."""
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not storage.isOpened():
        raise FileNotFoundError(path)
    try:
        matrix = np.asarray(storage.getNode('camera_matrix').mat(), dtype=np.float64)
        distortion = np.asarray(storage.getNode('distortion_coefficients').mat(),
                                dtype=np.float64).reshape(-1)
        size = (int(storage.getNode('image_width').real()),
                int(storage.getNode('image_height').real()))
    finally:
        storage.release()
    return Calibration(matrix.reshape(3, 3), distortion, size)
