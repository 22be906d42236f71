"""Options of semi-global matching (:func:`workflow.core.sgm.semi_global`).

A module of its own, without numba, so that stages and docs can read the bounds and help at
import time. The penalties are given per census bit: the census cost of a pixel is a Hamming
distance in bits, so a penalty that scales with the bit count keeps the balance between data
and smoothness when the census window changes.
"""

from __future__ import annotations

from dataclasses import dataclass

from .options import check_bounds, param
from .refine_options import refine_param


@dataclass(frozen=True)
class SgmOptions:
    """Options of :func:`~workflow.core.sgm.semi_global` (units in the names; docs/matching.md)."""

    census_width_px: int = param(9, "census window width (px)", min=3, max=15, odd=True)
    census_height_px: int = param(7, "census window height (px); width x height - 1 <= 63 bits",
                                  min=3, max=15, odd=True)
    p1_per_bit: float = param(0.25, "SGM penalty of a 1 px disparity change, as a fraction of "
                              "the census bit count (bits / bit)", min=0.0, max=4.0)
    p2_per_bit: float = param(2.0, "SGM penalty of a larger disparity jump, as a fraction of the "
                              "census bit count (bits / bit)", min=0.0, max=16.0)
    p2_gradient_gl: int = param(16, "P2 is divided by 1 + |intensity step| / this along a path "
                                "(grey levels); 0: constant P2", min=0, max=255)
    lr_check_px: float | None = param(2.0, "left-right check tolerance (px): the bad-2 bound "
                                      "(chosen by both cross-validation folds over 1 px); null: "
                                      "no check", min=0.0, nullable=True)
    uniqueness: float = param(0.0, "reject when the best non-adjacent aggregated cost is within "
                              "this fraction of the winner's (peak ratio)", min=0.0, max=0.99)
    max_cost_frac: float = param(1.0, "reject when the mean census cost of the cost_window_px "
                                 "square at the winning disparity exceeds this fraction of the "
                                 "bits (pure noise costs 0.5)", min=0.0, max=1.0)
    cost_window_px: int = param(1, "side of the square whose census cost at the winner is "
                                "tested (px)", min=1, max=15, odd=True)
    texture_sigmas: float = param(3.0, "a pixel is flat when its row, 1 px either side, has no "
                                  "horizontal step |I(x+1) - I(x-1)| above this many standard "
                                  "deviations of the camera noise's step (sqrt 2 x the noise, "
                                  "estimated from the left image)", min=0.0, max=20.0)
    flat_cost_frac: float = param(0.35, "flat pixels whose 5 x 5 neighbourhood's census cost "
                                  "at the winner is above this fraction of what two unrelated "
                                  "codes cost (half the bits for codes with half their bits set, "
                                  "as on noise) form an unmatchable surface where they make a "
                                  "region; it is rejected with every pixel whose census window "
                                  "reaches it", min=0.0, max=1.0)
    cost_by_density: bool = param(True, "what two unrelated codes cost is taken from the bit "
                                  "densities p of the two 5 x 5 windows, p_l (1 - p_r) + p_r (1 - "
                                  "p_l), instead of half the bits: below about 1 grey level of "
                                  "noise most census comparisons are ties, the codes nearly empty "
                                  "and their cost low at every disparity")
    blank_snr: float = param(1.66, "a pixel is blank when the mean square of the horizontal "
                             "second difference I(x-1) - 2 I(x) + I(x+1) over its census window "
                             "is at most this many times what camera noise alone gives "
                             "(estimated from the image's quietest windows; 1.66: 99 % of "
                             "windows of noise alone are blank); 0: off", min=0.0, max=100.0)
    blank_peak_frac: float = param(0.15, "a region of blank pixels is unmatchable where the "
                                   "mean peak ratio of its pixels over the census window is "
                                   "below this (the paths disagree)", min=0.0, max=1.0)
    blank_cost_ref: float = param(0.1, "a blank region's peak ratio is judged as if its "
                                  "census codes cost at least this fraction of the bits at "
                                  "every disparity but the winner's (noise: 0.5): codes that "
                                  "cost less everywhere (ties on a surface whose noise "
                                  "compression removed) carry no disparity of their own; 0.1: "
                                  "the largest that changes neither fold nor the textured JPEG "
                                  "scenes by more than 0.1 point; 0: the plain peak ratio",
                                  min=0.0, max=1.0)
    row_across_snr: float = param(20.0, "a blank pixel (blank_snr) is row-aligned when the mean "
                                  "square of the vertical second difference over its census "
                                  "window is at least this many times the camera noise's "
                                  "(the horizontal test's estimate): structure across the rows "
                                  "only, as on blind slats or brushed streaks", min=0.0,
                                  max=10000.0)
    row_margin: float = param(0.005, "a region of row-aligned pixels at least two census heights "
                              "tall is unmatchable where the mean over its pixels of the "
                              "unaggregated 5 x 5 census cost 2 px from the winner, less the "
                              "winner's, is below this fraction of the bits (the codes cannot "
                              "place the match to 2 px); 0: off", min=0.0, max=1.0)
    block_grid_ratio: float = param(1.05, "a JPEG block grid is found when the mean "
                                    "|second difference| (clipped at 8 grey levels) of the two "
                                    "columns at the 8 px block boundaries is at least this many "
                                    "times every other column phase's; the blank test then "
                                    "leaves those columns out (Middlebury PNGs: at most 1.01); "
                                    "0: never", min=0.0, max=10.0)
    region_peak_frac: float = param(0.3, "an unmatchable region is kept only where the mean peak "
                                    "ratio of the flat pixels in the census window is below "
                                    "this (noise gives about 0.1, a weakly textured surface that "
                                    "SGM matches 0.4 to 0.6); 1: off", min=0.0, max=1.0)
    speckle_px: int = param(0, "connected regions of at most this many pixels that differ "
                            "from their surroundings by more than 1 px are removed (px); 0: off",
                            min=0, max=100000)
    median_px: int = param(3, "median post-filter side over matched pixels (0, 3 or 5)",
                           choices=(0, 3, 5))
    subpixel: bool = param(True, "sub-pixel offset of the winner from the census costs at it "
                           "and its two neighbours (subpixel_fit); false: whole pixels")
    subpixel_fit: str = param("equiangular", "the curve fitted through the census costs at "
                              "the winner and its two neighbours: equiangular (two lines of "
                              "opposite slope, the shape of an L1-like cost such as census) or "
                              "parabola (the former default, locks towards whole pixels; "
                              "docs/matching.md Sub-pixel fit)",
                              choices=("equiangular", "parabola"))
    subpixel_window_px: int = param(9, "side of the square whose census costs the sub-pixel fit "
                                    "averages (px)", min=3, max=15, odd=True)
    subpixel_step_px: int = param(2, "that square is sampled every this many px (px; 9 and 2: "
                                  "the 25 samples of a 5 x 5 square, the same work, spread over "
                                  "more of the surface); half the side must be a multiple of it",
                                  min=1, max=4)
    subpixel_centre_px: int = param(0, "the fit is centred on the bottom of the square's cost "
                                    "basin around the SGM winner, walked down from the winner "
                                    "1 px at a time while a neighbour costs strictly less, at "
                                    "most this many px (px); 0: centred on the winner. 1 removes "
                                    "the pile of offsets at the +-0.5 px clip on slanted surfaces "
                                    "but lost on both Middlebury folds and on the real boards' "
                                    "untextured squares (docs/matching.md Sub-pixel fit)",
                                    min=0, max=3)
    row_correction_px: float = param(0.15, "where the rows of the pair are offset (a "
                                     "calibration a little off), measured from the first "
                                     "matches as an affine field (workflow/core/row_offsets.py), "
                                     "by at least this RMS over the image (px), the right view "
                                     "is resampled to line up and matched again; 0: never "
                                     "(docs/matching.md, Rows that do not line up)",
                                     min=0.0, max=10.0)
    refine: str = refine_param("parabola")

    @property
    def census_bits(self) -> int:
        return self.census_width_px * self.census_height_px - 1

    def check(self) -> str | None:
        """A one-line description of the first invalid option, or None."""
        problem = check_bounds(self)
        if problem:
            return problem
        if self.census_bits > 63:
            return (f"census window {self.census_width_px} x {self.census_height_px} has "
                    f"{self.census_bits} bits; at most 63 fit")
        if (self.subpixel_window_px // 2) % self.subpixel_step_px:
            return (f"subpixel_window_px {self.subpixel_window_px}: half the side must be a "
                    f"multiple of subpixel_step_px {self.subpixel_step_px}")
        if self.p2_penalty > 6000:
            return "p2_per_bit x census bits must stay below 6000 (int16 path costs)"
        return None

    @property
    def p1_penalty(self) -> int:
        return round(self.p1_per_bit * self.census_bits)

    @property
    def p2_penalty(self) -> int:
        return max(self.p1_penalty + 1, round(self.p2_per_bit * self.census_bits))
