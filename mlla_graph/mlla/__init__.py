"""MLLA: maximum-likelihood aerial-to-ground landmark matching (paper §3.2-3.5).

``Matcher.match_frame`` is the one entry point the estimators call; it returns a
``FrameMatchResult`` with one ``DetectionOutcome`` per detection, the position fixes
(eq. 6-12) and an optional PnP ``PoseFix``.
"""

from mlla_graph.mlla.matcher import (
    DetectionOutcome,
    FrameMatchResult,
    Matcher,
    RejectReason,
)
from mlla_graph.mlla.pnp import PoseFix
from mlla_graph.mlla.search_region import SearchRegion

__all__ = [
    "DetectionOutcome",
    "FrameMatchResult",
    "Matcher",
    "PoseFix",
    "RejectReason",
    "SearchRegion",
]
