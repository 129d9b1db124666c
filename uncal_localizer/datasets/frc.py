"""
The FRC 2024 field photos (../shared/data/photos/frc2024): detector -> WPILib map -> pose.

ROS-free. The folder (see its PROVENANCE.md) holds 1280 x 720 Microsoft LifeCam photos of
the 2024 field's AprilTags (tag36h11, 6.5 in), the official WPILib layout
``layout/2024-crescendo.json`` and a LifeCam calibration ``calibration/lifecam_1280.json``
(maybe of another unit: a reference, not truth). Its README.txt gives the camera height
(about 29.75 in = 0.756 m) and pitch (about 20 degrees up); a file name's number is the
distance in inches to the face of the named field element.

``python -m uncal_localizer.datasets.frc [FOLDER]`` prints, per photo and model, the camera
height, pitch, the distance to the seen tags' plane and their standard deviations.
"""

from dataclasses import dataclass
import os
from pathlib import Path
import re
import sys
from typing import List, Optional, Tuple

import cv2
import numpy as np

from .calibration import Calibration, load_calibration
from ..core.pose import PoseEstimate, solve_pose
from ..maps.landmark_map import LandmarkMap
from ..maps.wpilib_layout import load_layout, WpilibLayout
from ..vision.fiducials import FiducialDetector, to_detection_frame

ENV_VAR = 'UNCAL_FRC_DIR'
IMAGE_SIZE = (1280, 720)
INCH = 0.0254
CAMERA_HEIGHT_M = 29.75 * INCH  # README.txt
CAMERA_PITCH_DEG = 20.0  # README.txt, "~20 degrees pitch above horizontal"
# Real corners, real lens: the calibrated fits of the multi-tag photos leave 0.6-1.0 px RMS
# (lens model residual, blur, JPEG), so 1 px is the pixel sigma the covariances use.
PIXEL_SIGMA_PX = 1.0


@dataclass(frozen=True)
class Photo:
    """One photo: its path, the field element named and the distance in the name (m)."""

    path: Path
    element: str
    distance_m: Optional[float]


@dataclass(frozen=True)
class Observation:
    """The detections of one photo matched to the map: tag ids, landmark points, pixels."""

    tag_ids: np.ndarray
    points: np.ndarray
    pixels: np.ndarray


def default_root() -> Path:
    """Return the data folder: $UNCAL_FRC_DIR, else ../shared/data/photos/frc2024."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / 'shared' / 'data' / 'photos' / 'frc2024'


def photos(root: Path) -> List[Photo]:
    """Return the photos sorted by name, with the element and distance their names give."""
    found = []
    for path in sorted(Path(root).glob('*.jpg')):
        match = re.fullmatch(r'([A-Za-z]+?)_?(\d+)in', path.stem)
        if match:
            found.append(Photo(path, match.group(1), float(match.group(2)) * INCH))
        else:
            found.append(Photo(path, path.stem, None))
    return found


def field_layout(root: Path) -> WpilibLayout:
    """Return the official 2024 layout of the folder."""
    return load_layout(str(Path(root) / 'layout' / '2024-crescendo.json'))


def observe(image_path: Path, landmark_map: LandmarkMap,
            detector: Optional[FiducialDetector] = None) -> Observation:
    """Detect the tags of one photo and keep the landmarks the map knows."""
    image = cv2.imread(str(image_path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(image_path)
    found = (detector or FiducialDetector('DICT_APRILTAG_36h11')).detect(image)
    frame = to_detection_frame(found, 0, 'camera')
    index, known = landmark_map.lookup(frame.ids)
    tags = np.unique(frame.ids[known] // 10)
    return Observation(tags, landmark_map.positions[index[known]], frame.pixels[known])


def planes(layout: WpilibLayout, tag_ids) -> int:
    """Count the distinct planes the tags lie on (same normal and offset to 1 cm)."""
    keys = set()
    for tag_id in tag_ids:
        tag = layout.tag(int(tag_id))
        keys.add(tuple(np.round(np.r_[tag.normal, tag.normal @ tag.position] * 100)))
    return len(keys)


def solve(observation: Observation, model: str,
          calibration: Optional[Calibration] = None) -> PoseEstimate:
    """
    Solve one photo with ``model``, pixel sigma PIXEL_SIGMA_PX, the image centre as default.

    'calibrated' uses the calibration: the pixels are undistorted with it first.
    """
    pixels = observation.pixels
    kwargs = {}
    if model == 'calibrated':
        pixels = calibration.undistort(pixels)
        kwargs['intrinsics'] = calibration.intrinsics
    return solve_pose(observation.points, pixels, model=model, image_size=IMAGE_SIZE,
                      sigmas=np.full(len(pixels), PIXEL_SIGMA_PX),
                      rng=np.random.default_rng(0), **kwargs)


def pitch_deg(estimate: PoseEstimate) -> float:
    """Return the optical axis' elevation above the horizontal (field z up), degrees."""
    axis = estimate.rotation[2]  # the camera z axis in the world: the third row of R
    return float(np.degrees(np.arcsin(np.clip(axis[2], -1.0, 1.0))))


def pitch_std_deg(estimate: PoseEstimate) -> float:
    """Return the first-order standard deviation of :func:`pitch_deg` from the covariance."""
    axis = estimate.rotation[2]
    # world-frame rotation perturbation w: d(axis) = w x axis, so d(axis_z) = (axis x e_z) . w
    gradient = np.cross(axis, [0.0, 0.0, 1.0]) / max(np.sqrt(1.0 - axis[2] ** 2), 1e-9)
    variance = gradient @ estimate.covariance[3:6, 3:6] @ gradient
    return float(np.degrees(np.sqrt(max(variance, 0.0))))


def distance_to_tags(estimate: PoseEstimate, layout: WpilibLayout,
                     tag_ids) -> Tuple[float, float]:
    """
    Return the camera's signed distance to the seen tags' plane and its standard deviation.

    Along the face normal (WPILib +X, mean of the tags'), from the tags' mean position;
    negative means behind the tags, which a right map and a right pose never give.
    """
    normal = np.mean([layout.tag(int(t)).normal for t in tag_ids], axis=0)
    normal /= np.linalg.norm(normal)
    origin = np.mean([layout.tag(int(t)).position for t in tag_ids], axis=0)
    distance = float(normal @ (estimate.camera_position - origin))
    std = float(np.sqrt(normal @ estimate.covariance[:3, :3] @ normal))
    return distance, std


def main(argv: Optional[List[str]] = None) -> int:
    """Print the per-photo table of heights, pitches and distances for each model."""
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else default_root()
    layout = field_layout(root)
    landmark_map = layout.to_landmark_map()
    calibration = load_calibration(root / 'calibration' / 'lifecam_1280.json')
    detector = FiducialDetector('DICT_APRILTAG_36h11')
    print(f'reference: height {CAMERA_HEIGHT_M:.3f} m, pitch ~{CAMERA_PITCH_DEG:.0f} deg; '
          f'pixel sigma {PIXEL_SIGMA_PX} px; +- are 1-sigma from the covariance')
    print(f'{"photo":24s} {"tags":10s} {"model":10s} {"height m":>14s} {"pitch deg":>12s} '
          f'{"distance m":>14s} {"name m":>6s} {"f px":>6s}')
    for photo in photos(root):
        seen = observe(photo.path, landmark_map, detector)
        models = ['free'] if planes(layout, seen.tag_ids) > 1 else []
        for model in models + ['focal', 'calibrated']:
            tags = ','.join(str(t) for t in seen.tag_ids)
            try:
                estimate = solve(seen, model, calibration)
            except ValueError as error:
                print(f'{photo.path.name:24s} {tags:10s} {model:10s} refused: {error}')
                continue
            z, z_std = estimate.camera_position[2], np.sqrt(estimate.covariance[2, 2])
            distance, distance_std = distance_to_tags(estimate, layout, seen.tag_ids)
            name = f'{photo.distance_m:6.2f}' if photo.distance_m else '     -'
            print(f'{photo.path.name:24s} {tags:10s} {model:10s} {z:6.3f} +-{z_std:5.3f} '
                  f'{pitch_deg(estimate):5.1f} +-{pitch_std_deg(estimate):4.1f} '
                  f'{distance:6.2f} +-{distance_std:5.2f} {name} '
                  f'{estimate.intrinsics.fx:6.0f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
