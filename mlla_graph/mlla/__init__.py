"""MLLA: maximum-likelihood aerial-to-ground landmark matching (paper §3.2-3.5).

``Matcher.match_frame`` (``matcher``) is the one entry point the estimators call; it
returns a ``FrameMatchResult`` (``outcomes``) with one ``DetectionOutcome`` per detection,
the position fixes (eq. 6-12, ``measurement``) and an optional PnP ``PoseFix`` (``pnp``).
"""

from mlla_graph.mlla.matcher import Matcher
from mlla_graph.mlla.outcomes import DetectionOutcome, FrameMatchResult, RejectReason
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
