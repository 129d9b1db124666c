"""
Linear pose + free zero-skew internals from n >= 6 non-coplanar landmarks (Hartley DLT).

The 3x4 projection matrix of Eq. 1 is estimated linearly on normalised coordinates, then
split by RQ into internals and a rotation; the small skew the linear fit leaves is dropped.
"""

import numpy as np

from .projective import (all_in_front, check_correspondences, check_general_position,
                         decompose_rows, dlt_rows, normalise)
from ..candidate import Candidate

MIN_POINTS = 6


def solve_dlt(points_world: np.ndarray, pixels: np.ndarray) -> list[Candidate]:
    """
    Return [the DLT candidate], or [] when it does not put every landmark in front.

    Raises TooFewLandmarksError for n < 6, DegenerateConfigurationError for collinear or
    coplanar landmarks (or all but one coplanar), ShapeMismatchError / NonFiniteInputError
    for malformed input.
    """
    points_world, pixels = check_correspondences(points_world, pixels, MIN_POINTS)
    check_general_position(points_world, leave_one_out=True)
    norm = normalise(points_world, pixels)
    _, _, vh = np.linalg.svd(dlt_rows(norm.points_world, norm.pixels), full_matrices=False)
    candidate = decompose_rows(vh[-1].reshape(3, 4).tolist(), norm)
    if candidate is None or not all_in_front(candidate, points_world):
        return []
    return [candidate]
