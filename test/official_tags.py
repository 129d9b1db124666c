"""
The official AprilTag bitmaps (../shared/data/apriltag, AprilRobotics/apriltag-imgs) for tests.

These are the images people print; OpenCV's own marker generator turns them by 180 degrees,
so a detector tested only with OpenCV's markers agrees with itself. Tests that need them
skip when the folder is absent (``needs_official_tags``).
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'apriltag'
# family folder -> (file name prefix, OpenCV dictionary, number of tags)
FAMILIES = {
    'tag36h11': ('tag36_11', 'DICT_APRILTAG_36h11', 587),
    'tag25h9': ('tag25_09', 'DICT_APRILTAG_25h9', 35),
    'tag16h5': ('tag16_05', 'DICT_APRILTAG_16h5', 30),
}

PRESENT = all((ROOT / family).is_dir() for family in FAMILIES)
needs_official_tags = pytest.mark.skipif(not PRESENT,
                                         reason=f'official AprilTag images absent: {ROOT}')


def official_bits(family: str, tag_id: int) -> np.ndarray:
    """Return the official tag's black-bordered square (no white margin), 255 = white."""
    prefix = FAMILIES[family][0]
    path = ROOT / family / f'{prefix}_{tag_id:05d}.png'
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(path)
    return image[1:-1, 1:-1].copy()


def official_tag(family: str, tag_id: int, side_px: int) -> np.ndarray:
    """Return the official tag scaled (nearest neighbour) to side_px x side_px, upright."""
    bits = official_bits(family, tag_id)
    if side_px % bits.shape[0]:
        raise ValueError(f'side {side_px} px is not a multiple of {bits.shape[0]} cells')
    return cv2.resize(bits, (side_px, side_px), interpolation=cv2.INTER_NEAREST)
