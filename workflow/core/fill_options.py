"""Options of the Mondrian plane fill (:mod:`workflow.core.mondrian`), the ``planefill`` stage's
parameters (YAML ``stages.planefill``).

A module of its own so that the stage module can declare them without importing OpenCV
(``workflow check`` imports every stage). The ``internal`` fields are tuning constants of the
method, measured on Middlebury and the synthetic scenes (docs/planefill.md); projects do not set
them.
"""

from __future__ import annotations

from dataclasses import dataclass

from .options import param


@dataclass(frozen=True)
class FillOptions:
    """Options of :func:`~workflow.core.mondrian.fill`,
    :func:`~workflow.core.mondrian.mondrian_disparity` and
    :func:`~workflow.core.mondrian.edge_search_range` (units in the names)."""

    # for the window matcher's confidence (1 - best/second cost), below 0.1 more than a third of
    # the matches are off by > 2 px
    confidence_min: float = param(0.1, "window matches below this confidence are refilled",
                                  min=0.0, max=1.0)
    segment_scale: float = param(300.0, "colour segmentation scale (larger = bigger segments)",
                                 min=1.0)
    segment_min_px: int = param(40, "smallest colour segment (pixels)", min=1)
    colour_tol: float = param(45.0, "BGR distance under which two colours are the same "
                              "(grey levels)", min=1.0, max=442.0)
    # also the RANSAC inlier band and the largest edge residual
    plane_tol_px: float = param(1.0, "plane fit tolerance (px of disparity)", min=0.1, max=10.0)
    override_px: float = param(3.0, "kept matches farther than this from their segment's plane "
                               "are replaced by the plane (px)", min=0.5)
    range_margin_px: int = param(8, "margin added to the window disparity range for edge "
                                 "matching (px)", min=0, max=256)
    variant: str = param("trusted", "trusted: confidence-weighted robust planes bounded to their "
                         "support, texture measured against the camera noise; seed004: the first "
                         "version (unweighted RANSAC, unbounded planes, fixed texture threshold)",
                         choices=("trusted", "seed004"))
    bound_margin_px: float = param(2.0, "trusted: a plane is used only within the disparity span "
                                   "of its own support plus this margin (px)", min=0.0)
    override_interior: bool = param(False, "trusted: replace kept matches farther than "
                                    "override_px from their segment's plane everywhere, not only "
                                    "near segment borders and on untextured pixels")
    coverage_min: float = param(0.01, "trusted: a segment's matches support a plane when they "
                                 "cover at least this share of it (and min_support pixels)",
                                 min=0.0, max=1.0)
    min_support: int = param(20, "fewest window matches for a RANSAC plane (also at least 5 % "
                             "of the segment's pixels)", min=1, internal=True)
    min_inliers: float = param(0.5, "smallest inlier share of an accepted RANSAC plane",
                               min=0.0, max=1.0, internal=True)
    edge_lambda: float = param(0.01, "edge-plane search: energy per row of an excluded edge (px "
                               "of disparity residual)", min=0.0, internal=True)
    texture_min: float = param(2.0, "7x7 grey standard deviation under which a pixel counts as "
                               "untextured (grey levels)", min=0.0, internal=True)
    textured_share: float = param(0.5, "segments with at least this share of textured pixels "
                                  "keep their RANSAC plane; the others are searched from their "
                                  "edges", min=0.0, max=1.0, internal=True)
    border_px: int = param(4, "window matches this close to a segment border do not validate "
                           "edge planes (px)", min=0, internal=True)
    fill_margin_px: int = param(2, "matches this close to pixels the matcher filled itself "
                                "(finite, confidence 0) are not kept: its median filter mixes "
                                "them (px)", min=0, internal=True)
    planar_min: float = param(0.6, "a textured segment whose window matches fit its plane less "
                              "often than this share is taken as curved and interpolated "
                              "instead of plane-filled", min=0.0, max=1.0, internal=True)
    noise_factor: float = param(3.0, "trusted: pixels count as textured when their 7x7 grey std "
                                "exceeds this many times the camera noise sigma (estimated per "
                                "view)", min=0.0, internal=True)
    fill_rows_px: int = param(15, "trusted: the row-wise background fill of unsupported pixels is "
                              "evened out by a vertical median over this many rows (1 = off)",
                              min=1, internal=True)
    sparse_inliers: float = param(0.8, "trusted: smallest inlier share of a plane whose matches "
                                  "cover less than 5 % of its segment", min=0.0, max=1.0,
                                  internal=True)
    speckle_px: int = param(0, "trusted: matched regions of at most this many pixels whose "
                            "disparity differs from every neighbour by more than 1 px are not "
                            "trusted (removed before the fill; px; 0: keep all)", min=0,
                            max=100000)
    border_fill: str = param("occlusion", "trusted: pixels no match can exist for get the plane "
                             "of the background next to them along the row: none; border (the "
                             "left-border zone whose partner lies left of the right image); "
                             "occlusion (that zone and pixels occluded next to a depth edge)",
                             choices=("none", "border", "occlusion"))
    behind_gain: float = param(0.0, "trusted: an untextured segment whose plane comes from its "
                               "edges (a wall seen between objects in front of it) is placed "
                               "by a fronto-parallel sweep behind the contours of theirs it "
                               "passes through when the sweep's mean colour difference is lower "
                               "than its plane's by this share (relative; 0: any lower; "
                               "negative: off)", min=-1.0, max=0.9)
    behind_share: float = param(0.0, "trusted: the share of such a plane's owned edge rows that "
                                "must lie on the neighbour's plane too for the sweep to be tried "
                                "(0: every untextured edge plane that owns an edge is tried and "
                                "the sweep's evidence test decides; 0.5 missed the walls of "
                                "resampled views: docs/planefill.md, \"Walls of resampled "
                                "views\")", min=0.0, max=1.0, internal=True)
    behind_z: float = param(8.0, "trusted: the sweep's value replaces the plane only when their "
                            "paired per-pixel cost difference is this many standard errors above "
                            "zero (neighbouring pixels' costs are correlated, so well above the "
                            "2-3 of independent samples)", min=0.0, internal=True)
    unfatten_px: int = param(6, "trusted: beside a depth step of the kept matches, up to this "
                             "many pixels on the nearer side that carry the nearer disparity "
                             "but the farther side's colour are not trusted (fattening by the "
                             "matching window; px; 0: off)", min=0, max=64)
    unfatten_ratio: float = param(1.5, "trusted: such a pixel's colour must be this many times "
                                  "closer to the farther side's than to the nearer side's",
                                  min=1.0, internal=True)
    split_planes: int = param(8, "trusted: a segment whose own matches lie on several planes "
                              "(a surface in front of another of the same colour, a curved one) "
                              "gets up to this many planes, each used next to its matches (1: "
                              "one plane per segment)", min=1, max=16)
    split_reach_px: float = param(15.0, "trusted: a further plane of a split segment is used up "
                                  "to this far from its nearest match (px; farther: the "
                                  "segment's plane)", min=0.0, internal=True)
