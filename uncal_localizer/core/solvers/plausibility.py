"""
Order pose candidates by how plausible their internals are (no image needed, just K).

The minimal solver returns up to 4 exact cameras; real lenses have square-ish pixels and a
principal point near the image centre, which singles out the true one in ~99% of scenes.
"""

import math
from typing import Optional, Sequence

import numpy as np

from ..candidate import Candidate
from ..errors import ShapeMismatchError

# One "sigma" of implausibility: 10% aspect-ratio error, or a principal point off-centre by
# a fifth of the half-diagonal (80 px on 640x480). Tuned on the synthetic benchmark.
ASPECT_SIGMA = 0.1
PRINCIPAL_POINT_SIGMA = 0.2


def implausibility(candidate: Candidate, centre: tuple[float, float],
                   half_diagonal: float) -> float:
    """Return (ln(fx/fy) / 0.1)^2 + (|pp - centre| / (0.2 half_diagonal))^2; lower is better."""
    k = candidate.intrinsics
    if not (k.fx > 0.0 and k.fy > 0.0):
        return math.inf
    aspect = math.log(k.fx / k.fy) / ASPECT_SIGMA
    offset = math.hypot(k.u0 - centre[0], k.v0 - centre[1]) / (
        PRINCIPAL_POINT_SIGMA * half_diagonal)
    score = aspect * aspect + offset * offset
    return score if math.isfinite(score) else math.inf


def rank_candidates(candidates: Sequence[Candidate], image_size: Optional[tuple] = None, *,
                    pixels: Optional[np.ndarray] = None) -> list[Candidate]:
    """
    Return the candidates sorted most plausible first (stable for equal scores).

    The expected principal point is the centre of `image_size` (width, height) when given,
    else the centroid of `pixels` (the landmarks' image points), scaled by the half-diagonal
    of the image or of the pixels' bounding box. With neither, only the aspect ratio counts.
    The image centre is much the better prior: it picks the true minimal-solver root in
    98.7% of benchmark scenes (2961/3000), the pixel centroid in ~87%.
    """
    candidates = list(candidates)
    if len(candidates) < 2:
        return candidates
    if image_size is not None:
        width, height = (float(x) for x in image_size)
        if not (width > 0.0 and height > 0.0):
            raise ShapeMismatchError(
                f'image_size must be a positive (width, height), got {image_size}')
        centre, half_diagonal = (0.5 * width, 0.5 * height), 0.5 * math.hypot(width, height)
    elif pixels is not None:
        pixels = np.asarray(pixels, dtype=float).reshape(-1, 2)
        centre = tuple(pixels.mean(axis=0).tolist())
        half_diagonal = 0.5 * float(np.hypot(*np.ptp(pixels, axis=0)))
    else:
        centre, half_diagonal = (0.0, 0.0), math.inf
    if not half_diagonal > 0.0:
        half_diagonal = math.inf
    scores = [implausibility(c, centre, half_diagonal) for c in candidates]
    order = sorted(range(len(candidates)), key=scores.__getitem__)
    return [candidates[i] for i in order]
