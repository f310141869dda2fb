"""Rod images -> sub-pixel centreline points (dissertation ch. 3.2.1).  No I/O here.

HSV thresholding isolates the painted rod; a sliding window follows it from
the base to the tip; cross-sections along the normal, unmixed into background
and paint, give each point to a fraction of a pixel; the centreline is
resampled at even arc-length spacing with the last point at the tip.
"""

from ._arc import arc_table, chord_length, resample_even, smooth_curve
from ._profile import coverage, edges
from ._segment import DEFAULT_STEP_PX, RodShape, segment_rod
from ._threshold import LazyMask, clean_mask, hsv_mask
from ._track import SegmentError, Track, track_rod

__all__ = [
    "DEFAULT_STEP_PX",
    "LazyMask",
    "RodShape",
    "SegmentError",
    "Track",
    "arc_table",
    "chord_length",
    "clean_mask",
    "coverage",
    "edges",
    "hsv_mask",
    "resample_even",
    "segment_rod",
    "smooth_curve",
    "track_rod",
]
