"""
Which way up the installed OpenCV holds the AprilTag families, measured, not assumed.

OpenCV's ``DICT_APRILTAG_*`` dictionaries store each code turned by 180 degrees from the
official AprilTag images (OpenCV 4.x and 5.1; opencv/opencv#28823 changes it in a later
5.x), so ``detectMarkers`` calls the printed tag's bottom-right corner its first corner.
This module renders marker 0 and 1 of a family with the installed OpenCV and compares them
with the official codes below, which gives the quarter turns between the two; the
detector then re-labels corners so that corner k is the official k-th corner (top-left,
top-right, bottom-right, bottom-left of the printed tag) whatever OpenCV does.

The codes are the official data bits of tags 0 and 1 read row by row from the top-left
data cell of the printed tag, most significant bit first, 1 = white: AprilTag's classic
code words (e.g. 0xd5d628584 is tag36h11 id 0). They were checked against the official
images (AprilRobotics/apriltag-imgs) for 36h11, 25h9 and 16h5, and rendered from the
official tag36h10.c (codes and bit layout) for 36h10.
"""

from typing import Any, Dict, Tuple

import numpy as np

from .aruco_api import marker_image

# dictionary name -> (data cells per side, official codes of tags 0 and 1)
OFFICIAL_CODES: Dict[str, Tuple[int, Tuple[int, int]]] = {
    'DICT_APRILTAG_16h5': (4, (0x231b, 0x2ea5)),
    'DICT_APRILTAG_25h9': (5, (0x155cbf1, 0x1e4d1b6)),
    'DICT_APRILTAG_36h10': (6, (0x1ca92a687, 0x20521ac4c)),
    'DICT_APRILTAG_36h11': (6, (0xd5d628584, 0xd97f18b49)),
}


class OrientationError(ValueError):
    """The installed OpenCV's AprilTag markers match no rotation of the official tags."""


def official_image(bits: int, code: int) -> np.ndarray:
    """Return the official (bits + 2)^2 uint8 image of ``code``: black border, 255 = white."""
    cells = np.array([(code >> (bits * bits - 1 - i)) & 1 for i in range(bits * bits)],
                     dtype=np.uint8).reshape(bits, bits)
    image = np.zeros((bits + 2, bits + 2), np.uint8)
    image[1:-1, 1:-1] = 255 * cells
    return image


def official_quarter_turns(name: str, dictionary: Any) -> int:
    """
    Return r such that the official image of every tag is OpenCV's turned r times by 90°.

    Counter-clockwise turns as ``np.rot90``; 0 for dictionaries that are not AprilTag
    families (ArUco's own keep OpenCV's convention, which is theirs). Raise
    OrientationError if OpenCV's markers are no rotation of the official ones (then no
    corner order can be trusted).
    """
    if name not in OFFICIAL_CODES:
        return 0
    bits, codes = OFFICIAL_CODES[name]
    turns = set()
    for tag_id, code in enumerate(codes):
        opencv = marker_image(dictionary, tag_id, bits + 2)
        official = official_image(bits, code)
        matches = [r for r in range(4) if np.array_equal(np.rot90(opencv, r), official)]
        if len(matches) != 1:
            raise OrientationError(
                f'OpenCV {name} marker {tag_id} is no rotation of the official AprilTag '
                f'(code {code:#x}): this OpenCV build cannot label the corners of printed '
                f'tags; please report it with cv2.__version__')
        turns.add(matches[0])
    if len(turns) != 1:
        raise OrientationError(f'OpenCV {name} markers 0 and 1 disagree on their rotation '
                               f'from the official tags ({sorted(turns)})')
    return turns.pop()


def official_corner_order(quarter_turns: int) -> np.ndarray:
    """
    Return the indices that put OpenCV's corners (its marker's TL, TR, BR, BL) in official order.

    Turning OpenCV's marker image counter-clockwise by r quarters brings its corner r
    to the top-left, so official corner k is OpenCV's corner (k + r) mod 4.
    """
    return (np.arange(4) + int(quarter_turns)) % 4
