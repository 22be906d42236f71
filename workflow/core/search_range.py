"""An automatic disparity search range from sparse feature matches on a rectified pair.

On a rectified pair a scene point lies on the same image row in both views, at ``x_right =
x_left - d``. SIFT keypoints are matched between the grey views (nearest descriptor, Lowe's ratio
test, mutual best), and a match is kept only when it obeys the rectified epipolar constraint,
``|y_right - y_left| <= max_dy_px`` (about the median row difference where that is over half a
pixel: a pair whose rows are offset), and its disparity is physically possible, ``floor_px <= d <
width`` (``floor_px = -doffs``: a point at infinity). The range is the ``low_pct`` ..
``high_pct`` percentiles of the kept disparities, widened in depth and by a few pixels, and
clipped to what is possible.

Why each step (measurements in docs/matching.md, "Automatic search range"):

* **SIFT, not ORB**: on Middlebury 2014 both find enough matches, but SIFT's are right (within
  1 px of the ground truth) more often (82-90 % against 66-84 %) and its row differences are
  tighter (95th percentile of |dy| 0.3-0.8 px against 1.0-1.2 px).
* **The epipolar band** ``max_dy_px = 1.5``: over 21 Middlebury scenes it keeps 99.6 % of the
  right matches and drops a fifth of the wrong ones that passed the ratio and mutual tests.
* **Percentiles, not min/max**: 3.5 % of the kept matches are still more than 3 px off (up to
  17 % in one scene); the 1st and 99th percentiles ignore a few of them at either end.
* **The margin in depth**: features sit on texture, and surfaces without any, such as a blank wall
  behind the objects or a plain floor before them, reach beyond the matched disparities. A
  surface up to ``far_factor`` times farther than the farthest matched point and
  ``near_factor`` times nearer than the nearest stays inside (``d + doffs`` is proportional to
  1 / depth); ``margin_px`` more keeps room for the matchers' sub-pixel fit and left-right check
  where the matched range is narrow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from .options import param


#: The rows' offset of a pair is looked for among the matches within this many rows (px): a
#: calibration off by up to a few rows (the row correction of core/row_offsets.py lines up
#: 3 px); the epipolar band of ``max_dy_px`` is then centred on their median where that lies
#: more than :data:`RECENTRE_PX` from 0.
WIDE_DY_PX = 6.0
RECENTRE_PX = 0.5


@dataclass(frozen=True)
class SearchRangeOptions:
    """Constants of :func:`search_range` (documented in docs/matching.md; no project.yaml keys)."""

    detector: str = param("sift", "keypoints and descriptors: sift, or orb (compared in "
                          "docs/matching.md)", choices=("sift", "orb"), internal=True)
    max_features: int = param(4000, "most keypoints detected per view", min=100, internal=True)
    ratio: float = param(0.8, "Lowe's ratio test: nearest descriptor distance below this times "
                         "the second nearest", min=0.1, max=1.0, internal=True)
    max_dy_px: float = param(1.5, "largest row difference of a match on the rectified pair (px)",
                             min=0.0, internal=True)
    low_pct: float = param(1.0, "percentile of the matched disparities taken as the farthest "
                           "matched point (%)", min=0.0, max=50.0, internal=True)
    high_pct: float = param(99.0, "percentile of the matched disparities taken as the nearest "
                            "matched point (%)", min=50.0, max=100.0, internal=True)
    far_factor: float = param(2.0, "the range reaches this many times farther (in depth) than the "
                              "low percentile", min=1.0, internal=True)
    near_factor: float = param(1.25, "the range reaches this many times nearer (in depth) than "
                               "the high percentile", min=1.0, internal=True)
    margin_px: float = param(4.0, "added at each end after the depth factors (px)", min=0.0,
                             internal=True)
    min_matches: int = param(30, "fewest matches a range is derived from", min=1, internal=True)


@dataclass(frozen=True)
class SearchRange:
    """A search range ``d_min <= d < d_max`` (px), or why none was found (``d_min`` None)."""

    d_min: int | None
    d_max: int | None
    matches: int                       # feature matches the range was derived from
    reason: str | None = None          # why there is no range
    disparities: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @property
    def found(self) -> bool:
        return self.d_min is not None


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def _features(grey: np.ndarray, opts: SearchRangeOptions):
    make = cv2.SIFT_create if opts.detector == "sift" else cv2.ORB_create
    kp, des = make(nfeatures=opts.max_features).detectAndCompute(grey, None)
    return np.array([k.pt for k in kp], np.float64).reshape(-1, 2), des


def feature_matches(left: np.ndarray, right: np.ndarray, *, floor_px: float = 0.0,
                    opts: SearchRangeOptions = SearchRangeOptions()) -> np.ndarray:
    """Matched keypoints of a rectified pair: an (N, 4) array ``x_left, y_left, d, dy`` (px;
    ``d = x_left - x_right``, ``dy = y_right - y_left``), epipolar constraint applied.

    Parameters
    ----------
    left, right : the rectified views (grey or BGR).
    floor_px : the smallest physically possible disparity (``-doffs``: a point at infinity).
    """
    gl, gr = _grey(left), _grey(right)
    width = gl.shape[1]
    (xl, dl), (xr, dr) = _features(gl, opts), _features(gr, opts)
    if dl is None or dr is None or len(xl) < 2 or len(xr) < 2:
        return np.zeros((0, 4))
    bf = cv2.BFMatcher(cv2.NORM_L2 if opts.detector == "sift" else cv2.NORM_HAMMING)
    back = {m[0].queryIdx: m[0].trainIdx for m in bf.knnMatch(dr, dl, k=1) if m}
    rows = []
    for m in bf.knnMatch(dl, dr, k=2):
        if len(m) < 2 or m[0].distance >= opts.ratio * m[1].distance:
            continue
        i, j = m[0].queryIdx, m[0].trainIdx
        if back.get(j) != i:                      # not the right keypoint's best: ambiguous
            continue
        d, dy = xl[i, 0] - xr[j, 0], xr[j, 1] - xl[i, 1]
        if abs(dy) <= max(opts.max_dy_px, WIDE_DY_PX) and floor_px <= d < width:
            rows.append((xl[i, 0], xl[i, 1], d, dy))
    rows = np.array(rows, np.float64).reshape(-1, 4)
    # the band is centred on the rows' own offset where that is over half a pixel (a pair
    # whose calibration is off by a few rows keeps its matches; the matchers then line the
    # rows up, core/row_offsets.py); an aligned pair keeps the band about 0, as before
    centre = float(np.median(rows[:, 3])) if len(rows) else 0.0
    if abs(centre) <= RECENTRE_PX:
        centre = 0.0
    return rows[np.abs(rows[:, 3] - centre) <= opts.max_dy_px]


def range_from_disparities(d: np.ndarray, width: int, *, floor_px: float = 0.0,
                           opts: SearchRangeOptions = SearchRangeOptions()) -> SearchRange:
    """The search range of matched disparities ``d`` (see the module docstring).

    ``floor_px`` is the smallest possible disparity (``-doffs``); the range never starts below
    it, nor below ``1 - width``, and ends at ``width`` at most.
    """
    d = np.asarray(d, np.float64)
    if len(d) < opts.min_matches:
        return SearchRange(None, None, len(d), f"only {len(d)} feature matches between the "
                           f"rectified views, a range needs {opts.min_matches}", d)
    lo, hi = np.percentile(d, [opts.low_pct, opts.high_pct])
    doffs = -floor_px                     # d + doffs is proportional to 1 / depth
    far = (lo + doffs) / opts.far_factor - doffs - opts.margin_px
    near = (hi + doffs) * opts.near_factor - doffs + opts.margin_px
    d_min = max(math.floor(far), math.ceil(floor_px), 1 - width)
    d_max = min(math.ceil(near) + 1, width)
    d_min = max(d_min, d_max - width)         # never wider than the image
    if d_max <= d_min:
        return SearchRange(None, None, len(d), f"the matched disparities {lo:.1f}..{hi:.1f} px "
                           f"leave no possible range", d)
    return SearchRange(int(d_min), int(d_max), len(d), None, d)


def search_range(left: np.ndarray, right: np.ndarray, *, floor_px: float = 0.0,
                 opts: SearchRangeOptions = SearchRangeOptions()) -> SearchRange:
    """The disparity search range of a rectified pair from its feature matches.

    Returns a :class:`SearchRange`; without enough matches (views without texture) its
    ``d_min`` is None and ``reason`` says why.
    """
    m = feature_matches(left, right, floor_px=floor_px, opts=opts)
    return range_from_disparities(m[:, 2], _grey(left).shape[1], floor_px=floor_px, opts=opts)
