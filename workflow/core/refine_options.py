"""Options of the sub-pixel refinement (:func:`workflow.core.refine.refine_disparity`).

A module of its own, without numba, so that the matchers' options (:mod:`.match_options`,
:mod:`.sgm_options`), the ``match`` stage and the docs can read the choices and help at import
time. The YAML key is one, ``refine`` (declared by :func:`refine_param` in both matchers'
options); the constants of the method are the ``internal`` fields of :class:`RefineOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass

from .options import param

#: Sub-pixel steps: the matcher's parabola alone, the parabola followed by the slanted-window
#: Gauss-Newton refinement on the images, or that refinement dropping the matches it refutes
#: (docs/matching.md, "Sub-pixel refinement").
REFINES = ("parabola", "lk", "lk-strict")


def refine_param(default: str):
    """The ``refine`` option of a matcher (the same choices and help in every matcher)."""
    return param(default, "sub-pixel step: parabola (through the costs at the winner and its "
                 "neighbours) or lk (the parabola's value refined on the rectified images by "
                 "Gauss-Newton on a 9 x 9 window slanted by the neighbouring matches, grown up "
                 "to 33 x 33 where it has no texture, gain and offset free; a match whose window "
                 "has under half its weight on matches of its surface, or whose fit leaves it "
                 "by more than 2 px, takes the plane of the refined matches around it, or keeps "
                 "the parabola's value without them) or lk-strict (lk, but those matches are "
                 "dropped: a hole for the fill instead of an unconfirmed value)",
                 choices=REFINES)


@dataclass(frozen=True)
class RefineOptions:
    """Constants of :func:`~workflow.core.refine.refine_disparity` (docs/matching.md)."""

    window_px: int = param(9, "side of the window whose intensities are compared (px)", min=3,
                           max=31, odd=True, internal=True)
    max_window_px: int = param(33, "a window without texture along the rows grows (2 w - 1) up "
                               "to this side (px), sampled on the base window's grid of samples (every 2nd, 4th ... "
                               "pixel); window_px: no growing", min=3, max=63,
                               odd=True, internal=True)
    plane_px: int = param(9, "side of the square of neighbouring matches the local disparity "
                          "plane (the window's slant) is fitted to (px)", min=3, max=31,
                          odd=True, internal=True)
    same_surface_px: float = param(3.0, "neighbours whose disparity is further than this from "
                                   "the pixel's (for the plane) or from the plane (for the "
                                   "window) belong to another surface and are left out (px)",
                                   min=0.1, internal=True)
    max_shift_px: float = param(2.0, "largest move from the matcher's disparity; beyond it the "
                                "matcher's value stays (px)", min=0.1, max=4.0, internal=True)
    iterations: int = param(10, "Gauss-Newton iterations at most", min=1, max=100,
                            internal=True)
    tolerance_px: float = param(0.02, "converged when a step moves the disparity less than "
                                "this (px; a tenth of the refined matches' own error of "
                                "0.2-0.3 px)", min=0.0, internal=True)
    smooth_sigma_px: float = param(0.7, "Gaussian pre-smoothing of both images (px; the same "
                                   "on both, so no shift): less noise in the gradients",
                                   min=0.0, max=5.0, internal=True)
    min_support: float = param(0.5, "share of the window's (Gaussian) weight that must lie on "
                               "matched pixels of the same surface", min=0.0, max=1.0,
                               internal=True)
    predict_px: int = param(17, "side of the square whose refined matches predict (by their "
                            "plane) a match lk could not refine (NO_SUPPORT, DIVERGED; px)",
                            min=3, max=63, odd=True, internal=True)
    predict_min: int = param(12, "fewest refined neighbours for that prediction; fewer: the "
                             "match keeps its value", min=3, internal=True)
    passes: int = param(2, "refinements, each fitting the planes to the previous result",
                        min=1, max=5, internal=True)
