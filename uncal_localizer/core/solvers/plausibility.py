"""
Order pose candidates by how plausible their internals are (no image needed, just K).

The minimal solver returns up to 4 exact cameras. The score is a negative log prior
(Gaussian, independent terms, in units of its sigma):

* aspect: ln(fx / fy) / ASPECT_SIGMA (square-ish pixels);
* principal point: (u0 - cx) / (PRINCIPAL_POINT_SIGMA width) and likewise for v0 and the
  height (near the image centre, judged per axis so a wide image is not favoured);
* focal range: ln(sqrt(fx fy) / diagonal) / FOCAL_SIGMA, a weak pull towards a 53 degree
  diagonal field of view (only with an image size).

Measured on the synthetic benchmark (12 000 scenes, 4 seeds, bench/pose_core.py setting):
the true root ranks first in 98.5 % (98.2-98.6 % per seed; the old radial score 98.4 %).
The rest are roots whose internals agree with the truth to 0.1 %: no internals prior can
split them (their camera centres are 2.6 cm apart in the median).
"""

import math
from typing import Optional, Sequence

import numpy as np

from ..candidate import Candidate
from ..errors import ShapeMismatchError

ASPECT_SIGMA = 0.1
PRINCIPAL_POINT_SIGMA = 0.1
FOCAL_SIGMA = 0.5


def implausibility(candidate: Candidate, centre: tuple[float, float],
                   size: tuple[float, float], diagonal: Optional[float] = None) -> float:
    """
    Return the negative log prior (x 2) of the candidate's internals; lower is better.

    ``size`` (width, height) scales the principal-point offsets from ``centre``;
    ``diagonal`` (the image diagonal) adds the focal-range term when given.
    """
    k = candidate.intrinsics
    if not (k.fx > 0.0 and k.fy > 0.0):
        return math.inf
    aspect = math.log(k.fx / k.fy) / ASPECT_SIGMA
    du = (k.u0 - centre[0]) / (PRINCIPAL_POINT_SIGMA * size[0])
    dv = (k.v0 - centre[1]) / (PRINCIPAL_POINT_SIGMA * size[1])
    score = aspect * aspect + du * du + dv * dv
    if diagonal is not None:
        focal = math.log(math.sqrt(k.fx * k.fy) / diagonal) / FOCAL_SIGMA
        score += focal * focal
    return score if math.isfinite(score) else math.inf


def rank_candidates(candidates: Sequence[Candidate], image_size: Optional[tuple] = None, *,
                    pixels: Optional[np.ndarray] = None) -> list[Candidate]:
    """
    Return the candidates sorted most plausible first (stable for equal scores).

    The expected principal point is the centre of `image_size` (width, height) when given,
    else the centroid of `pixels` (the landmarks' image points), with offsets scaled by the
    image's or the pixels' bounding-box sides. With neither, only the aspect ratio counts.
    The image centre is much the better prior (the pixel centroid picks the true root in
    ~87 % of benchmark scenes).
    """
    candidates = list(candidates)
    if len(candidates) < 2:
        return candidates
    diagonal = None
    if image_size is not None:
        width, height = (float(x) for x in image_size)
        if not (width > 0.0 and height > 0.0):
            raise ShapeMismatchError(
                f'image_size must be a positive (width, height), got {image_size}')
        centre, size = (0.5 * width, 0.5 * height), (width, height)
        diagonal = math.hypot(width, height)
    elif pixels is not None:
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
        centre = tuple(pixels.mean(axis=0).tolist())
        size = tuple(float(x) for x in np.ptp(pixels, axis=0))
    else:
        centre, size = (0.0, 0.0), (math.inf, math.inf)
    size = tuple(x if x > 0.0 else math.inf for x in size)
    scores = [implausibility(c, centre, size, diagonal) for c in candidates]
    order = sorted(range(len(candidates)), key=scores.__getitem__)
    return [candidates[i] for i in order]
