"""Options of window stereo matching (:func:`workflow.core.matching.match`).

A module of its own, without OpenCV, so that the ``match`` stage can take the bounds and help of
its window-method keys from here (:func:`workflow.core.options.override`) at import time.
"""

from __future__ import annotations

from dataclasses import dataclass

from .options import check_bounds, param
from .refine_options import refine_param

#: Per-pixel matching costs (:mod:`workflow.core.costs`).
COSTS = ("sad", "ssd", "zncc", "census")
#: Window aggregations of :func:`workflow.core.matching.match`.
AGGREGATIONS = ("box", "shiftable", "adaptive")


@dataclass(frozen=True)
class MatchOptions:
    """Options of :func:`~workflow.core.matching.match` (units in the names; docs/matching.md).

    ``aggregation``: ``box`` (fixed square), ``shiftable`` (the best of all square windows that
    contain the pixel) or ``adaptive`` (seed 001: several window sizes, cost ``mean + std`` of
    the matching error, biased towards the larger windows).
    """

    cost: str = param("census", "matching cost", choices=COSTS)
    window_px: int = param(9, "aggregation window side (px)", min=1, max=63, odd=True)
    aggregation: str = param("box", "window aggregation: box, shiftable or adaptive",
                             choices=AGGREGATIONS)
    adaptive_windows_px: tuple[int, ...] = param((3, 5, 7, 9, 11), "window sides tried by the "
                                                 "adaptive aggregation (px)", min=1)
    adaptive_bias: float = param(0.9, "relative cost discount of the largest adaptive window "
                                 "(0 = no bias)", min=0.0, max=1.0)
    census_px: int = param(5, "census window side (px)", min=3, max=7, odd=True)
    prune_delta: float | None = param(None, "seed 000's pruning: candidates whose centre "
                                      "intensities differ by this or more are not considered "
                                      "(grey levels); null: no pruning", min=0.0, nullable=True)
    colour: bool = param(False, "match colour (sad/ssd) instead of grey")
    # None: no left-right check
    lr_check_px: float | None = param(1.0, "left-right check tolerance (px)", min=0.0,
                                      nullable=True)
    # rejects a pixel when a non-adjacent disparity costs less than best / (1 - uniqueness)
    uniqueness: float = param(0.0, "uniqueness ratio", min=0.0, max=0.99)
    subpixel: bool = param(True, "parabola sub-pixel refinement of the winning disparity")
    refine: str = refine_param("parabola")
    fill: bool = param(False, "scanline fill of rejected pixels")
    median_px: int = param(3, "median post-filter side (0, 3 or 5)", choices=(0, 3, 5))

    def check(self) -> str | None:
        """A one-line description of the first invalid option, or None."""
        problem = check_bounds(self)
        if problem:
            return problem
        if self.aggregation == "adaptive" and self.cost in ("zncc", "census"):
            return "adaptive aggregation works on sad or ssd errors"
        return None
