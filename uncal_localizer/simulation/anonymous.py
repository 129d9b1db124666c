"""
Anonymous detections for the simulator (issue 19): ids removed, misses and clutter added.

``anonymize`` turns a scenario's SimFrame into what a detector of look-alike landmarks
gives: the detections of the map's anonymous landmarks lose their ids, each is missed with
probability ``missed``, round(clutter x detections) false detections are drawn uniformly
in the image, and the anonymous pixels are shuffled (their order says nothing). The truth
per anonymous detection (map id, -1 for clutter) is returned beside it.
"""

from dataclasses import dataclass

import numpy as np

from .scenarios import SimFrame
from ..detections.anonymous import MixedDetections
from ..detections.frame import DetectionFrame


@dataclass(frozen=True)
class AnonymousSimFrame:
    """The mixed detections of one frame and the true map id of each anonymous pixel."""

    detections: MixedDetections
    truth_ids: np.ndarray  # (k,) int64, -1 for clutter
    kept: np.ndarray  # (n,) bool over the SimFrame's detections: not missed


def anonymize(frame: SimFrame, rng: np.random.Generator, anonymous_ids: np.ndarray,
              image_size: tuple, *, clutter: float = 0.2, missed: float = 0.2,
              sigma_px: float = 0.5, frame_id: str = 'camera') -> AnonymousSimFrame:
    """
    Return ``frame`` as a detector of anonymous landmarks would report it.

    Only detections of ``anonymous_ids`` lose their ids (and may be missed); the others
    stay identified. Clutter is round(clutter x anonymous detections kept), at least one
    when ``clutter`` > 0 and any are kept. Pixels carry sigma ``sigma_px``.
    """
    if not (0.0 <= clutter and 0.0 <= missed < 1.0):
        raise ValueError(f'clutter must be >= 0 and missed in [0, 1); got {clutter}, {missed}')
    anonymous = np.isin(frame.ids, anonymous_ids)
    kept = ~anonymous | (rng.random(len(frame.ids)) >= missed)
    take = anonymous & kept
    pixels, truth = frame.pixels[take], frame.ids[take].astype(np.int64)
    false = int(round(clutter * len(pixels)))
    if clutter > 0.0 and len(pixels):
        false = max(false, 1)
    width, height = image_size
    fake = rng.uniform((0.0, 0.0), (width, height), size=(false, 2))
    all_pixels = np.vstack((pixels, fake))
    all_truth = np.concatenate((truth, np.full(false, -1, dtype=np.int64)))
    order = rng.permutation(len(all_pixels))
    named = ~anonymous
    identified = DetectionFrame(frame.stamp_ns, frame_id, frame.ids[named],
                                frame.pixels[named], np.full(int(named.sum()), sigma_px))
    detections = MixedDetections(identified, all_pixels[order],
                                 np.full(len(all_pixels), sigma_px))
    return AnonymousSimFrame(detections, all_truth[order], kept)
