"""Regions whose texture runs along the epipolar lines: structured across the rows, blank along
them (issue 14; docs/matching.md "Texture along the rows").

A disparity is fixed only by intensity structure along the row. Where a surface varies across
the rows but not along them (window-blind slats, a brushed plate's streaks, shelf edges), the
census bits that compare rows above and below are set and agree at every disparity, so the codes
are far from blank and their cost at the winner is low, but the bits that could place the match
change only with noise: the unaggregated cost curve is flat, SGM takes a disparity from its
paths or from noise and the left-right check passes. The blank test (:func:`sgm.finish`) judges
such a region by its SGM peak ratio, which the paths' margin keeps above its bound.

What is tested here, on the blank test's own measure of along-row signal:

1. **Across-row structure**: the mean square of the vertical second difference
   ``I(y-1) - 2 I(y) + I(y+1)`` over the census window against the same camera noise as the
   horizontal one (:func:`vertical_snr`). A pixel is *row-aligned* when its window is blank along
   the row (``snr_h <= blank_snr``) and ``snr_v >= row_across_snr``: its codes are not blank,
   but what sets them does not depend on the disparity.
2. **Tall**: only row-aligned pixels in a vertical run of at least two census heights plus one
   (an opening by a vertical line) count. A strip of a few rows (a horizontal edge) has its
   disparity from the textured rows above and below it, which SGM's vertical paths carry in;
   repeated slats stack row-aligned windows over many rows.
3. **Evidence of their own codes**: a region (8-connected) is unmatchable when the mean over its
   pixels of the unaggregated 5 x 5 census margin at the bad-2 distance, ``min(C(d* - 2),
   C(d* + 2)) - C(d*)`` (a fraction of the bits, :func:`census_margin`), is below
   ``row_margin``: the codes cannot tell the winner from a disparity 2 px away.
"""

from __future__ import annotations

import numpy as np

#: Side of the opening that drops stray row-aligned pixels (as the blank test's).
_OPEN_PX = 5


def vertical_snr(grey: np.ndarray, window: tuple[int, int], snr_h: np.ndarray) -> np.ndarray:
    """Across-row signal of each pixel's ``window`` (rows, columns): the mean of ``(I(y-1) - 2
    I(y) + I(y+1))^2`` over the window divided by the camera noise's energy that
    :func:`~workflow.core.sgm.horizontal_snr` (``snr_h``) divided by. That noise is recovered as
    the median of ``E_h / snr_h`` (one constant where no JPEG grid was found)."""
    import cv2

    g = grey.astype(np.float32)
    k = (window[1], window[0])
    # one direction at a time, each map freed once read (the matcher's peak RSS at 6 MP)
    sh = np.zeros_like(g)
    sh[:, 1:-1] = g[:, :-2] - 2 * g[:, 1:-1] + g[:, 2:]
    e_h = cv2.blur(sh * sh, k, borderType=cv2.BORDER_REPLICATE)
    del sh
    use = snr_h > 0
    noise = float(np.median(e_h[use] / snr_h[use])) if use.any() else 0.5
    del e_h, use
    sv = np.zeros_like(g)
    sv[1:-1] = g[:-2] - 2 * g[1:-1] + g[2:]
    del g
    e_v = cv2.blur(sv * sv, k, borderType=cv2.BORDER_REPLICATE)
    del sv
    return (e_v / max(noise, 1e-6)).astype(np.float32)


def census_margin(raw: dict, cost5: np.ndarray, bits: float, need: np.ndarray, match_cost,
                  step: int = 2) -> np.ndarray:
    """Unaggregated 5 x 5 census cost ``step`` disparities either side of the SGM winner, the
    lower of the two, less the winner's ``cost5`` (fractions of the ``bits``), at the ``need``
    pixels; NaN elsewhere and where neither side is inside the search range and the right
    image. ``match_cost``: :func:`workflow.core.sgm.match_cost` (passed in: sgm imports this
    module)."""
    d_int, n_disp = raw["d_int"], raw["n_disp"]
    ok = need & (d_int >= 0)
    lo = np.where(ok & (d_int >= step), d_int - step, -1).astype(d_int.dtype)
    hi = np.where(ok & (d_int + step < n_disp), d_int + step, -1).astype(d_int.dtype)
    c_lo = match_cost(raw["code_l"], raw["code_r"], lo, raw["min_disp"], 2) / np.float32(bits)
    c_hi = match_cost(raw["code_l"], raw["code_r"], hi, raw["min_disp"], 2) / np.float32(bits)
    with np.errstate(invalid="ignore"):
        margin = np.fmin(c_lo, c_hi) - cost5
    return np.where(ok & np.isfinite(margin), margin, np.nan).astype(np.float32)


def low_mean_regions(mask: np.ndarray, values: np.ndarray, limit: float) -> np.ndarray:
    """The 8-connected regions of ``mask`` whose mean of the finite ``values`` is below
    ``limit`` (a region without any finite value is kept)."""
    import cv2

    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    ok = np.isfinite(values)
    total = np.bincount(labels[ok], weights=values[ok].astype(np.float64), minlength=n)
    count = np.bincount(labels[ok], minlength=n)
    low = (count > 0) & (total < limit * np.maximum(count, 1))
    low[0] = False                                  # label 0: outside the mask
    return low[labels]


def row_aligned_regions(raw: dict, snr_h: np.ndarray, cost5: np.ndarray, opts,
                        match_cost) -> np.ndarray:
    """The unmatchable regions of row-aligned texture (module text), as a bool mask of the
    pixels whose own window lacks along-row evidence; the caller grows it like the blank
    regions. ``opts``: :class:`~workflow.core.sgm_options.SgmOptions` (``blank_snr``,
    ``row_across_snr``, ``row_margin``, the census size); ``match_cost`` as in
    :func:`census_margin`."""
    import cv2

    window = (opts.census_height_px, opts.census_width_px)
    aligned = (snr_h <= opts.blank_snr) & (vertical_snr(raw["grey"], window, snr_h)
                                           >= opts.row_across_snr)
    aligned = cv2.morphologyEx(aligned.astype(np.uint8), cv2.MORPH_OPEN,
                               np.ones((_OPEN_PX, _OPEN_PX), np.uint8))
    tall = np.ones((2 * opts.census_height_px + 1, 1), np.uint8)
    aligned = cv2.morphologyEx(aligned, cv2.MORPH_OPEN, tall).astype(bool)
    if not aligned.any():
        return aligned
    margin = census_margin(raw, cost5, opts.census_bits, aligned, match_cost)
    return low_mean_regions(aligned, margin, opts.row_margin)
