"""
Localization from anonymous detections (issue 19): no landmark ids in the image.

ROS-free. ``contract`` says what an anonymous detection and an anonymous landmark are;
``five_point`` computes the projective invariants of five coplanar points; ``index``
builds the off-line invariants database of a map (the paper's Sec. 5); ``cold_start``
queries it with anonymous pixels and verifies the candidates with ``solve_pose``, one
module a stage: ``lookup`` (the index's hits), ``generation`` (rough poses and their
support), ``search`` (the pool and its best-first order), ``verification`` (the fits),
``pair_search`` (planar motion's pairs) and ``square_search`` (square markers).
"""

from .cold_start import ColdStartResult, ColdStartStats, localize_anonymous
from .contract import ANONYMOUS_ID, anonymous_mask
from .index import build_index, InvariantIndex

__all__ = ['ANONYMOUS_ID', 'anonymous_mask', 'build_index',
           'ColdStartResult', 'ColdStartStats', 'InvariantIndex', 'localize_anonymous']
