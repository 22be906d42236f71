"""Window stereo matching with O(H x W) memory (seeds 000 and 001).

The pipeline for a rectified pair (left pixel ``x`` matches right pixel ``x - d``):

1. a per-pixel cost for each disparity (:mod:`workflow.core.costs`: SAD, SSD, census; ZNCC is
   windowed by construction);
2. aggregation over a window: ``box`` (fixed square), ``shiftable`` (the best of all square
   windows that contain the pixel: a box sum followed by a min filter), or ``adaptive`` (seed
   001: several window sizes, cost ``mean + std`` of the matching error, biased towards the
   larger windows);
3. optional pruning (seed 000): a candidate whose centre intensities differ by ``delta`` or more
   is not considered;
4. winner-take-all, streamed over disparities: a running best, second best and the costs of the
   best's two neighbours (for the sub-pixel parabola) are kept, never the cost volume. The right
   view's winners come from the same slices (the right pixel ``x - d`` sees the same cost), so
   the left-right check costs no second matching pass;
5. refinement: left-right consistency check, uniqueness ratio, parabola sub-pixel offset, an
   optional scanline fill of rejected pixels from the lower-disparity (background) neighbour,
   and a median filter.

The result holds ``inf`` where there is no estimate and a confidence in [0, 1].
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from .costs import COSTS, box, make_cost, to_grey, valid_columns

AGGREGATIONS = ("box", "shiftable", "adaptive")


@dataclass(frozen=True)
class MatchOptions:
    """Options of :func:`match` (units in the names; see docs/matching.md).

    Attributes
    ----------
    cost : "sad", "ssd", "zncc" or "census".
    window_px : side of the aggregation window (odd).
    aggregation : "box", "shiftable" or "adaptive".
    adaptive_windows_px : window sides tried by the adaptive aggregation.
    adaptive_bias : relative cost discount of the largest adaptive window (0 = no bias).
    census_px : side of the census transform window (odd, <= 7).
    prune_delta : seed 000's intensity threshold (grey levels); None disables pruning.
    colour : match colour (summed over channels) instead of grey, for SAD/SSD.
    lr_check_px : largest left-right disparity difference kept; None disables the check.
    uniqueness : reject when a non-adjacent disparity costs less than ``best / (1 - uniqueness)``.
    subpixel : parabola refinement of the winning disparity.
    fill : fill rejected pixels from the lower-disparity valid neighbour on the scanline.
    median_px : median filter side applied to the result (0, 3 or 5).
    """

    cost: str = "census"
    window_px: int = 9
    aggregation: str = "box"
    adaptive_windows_px: tuple[int, ...] = (3, 5, 7, 9, 11)
    adaptive_bias: float = 0.1
    census_px: int = 5
    prune_delta: float | None = None
    colour: bool = False
    lr_check_px: float | None = 1.0
    uniqueness: float = 0.0
    subpixel: bool = True
    fill: bool = False
    median_px: int = 3

    def check(self) -> str | None:
        """A one-line description of the first invalid option, or None."""
        if self.cost not in COSTS:
            return f"cost must be one of {', '.join(COSTS)} (got {self.cost!r})"
        if self.aggregation not in AGGREGATIONS:
            return f"aggregation must be one of {', '.join(AGGREGATIONS)} (got {self.aggregation!r})"
        if self.window_px < 1 or self.window_px % 2 == 0:
            return f"window_px must be odd and >= 1 (got {self.window_px})"
        if self.census_px not in (3, 5, 7):
            return f"census_px must be 3, 5 or 7 (got {self.census_px})"
        if self.median_px not in (0, 1, 3, 5):
            return f"median_px must be 0, 3 or 5 (got {self.median_px})"
        if not 0 <= self.uniqueness < 1:
            return f"uniqueness must be in [0, 1) (got {self.uniqueness})"
        if self.aggregation == "adaptive" and self.cost in ("zncc", "census"):
            return "adaptive aggregation works on sad or ssd errors"
        return None


@dataclass(frozen=True)
class MatchResult:
    """Disparity (float32 px, inf = none), confidence (float32 [0, 1]) and the raw parts."""

    disparity: np.ndarray
    confidence: np.ndarray
    matched: np.ndarray      # bool: estimate from matching (before any fill)
    filled: np.ndarray       # bool: estimate from the scanline fill


class _Aggregator:
    """Turns a cost model's slices into aggregated window costs (lower is better)."""

    def __init__(self, model, opts: MatchOptions, grey_l: np.ndarray, grey_r: np.ndarray):
        self.model, self.opts = model, opts
        self.grey_l, self.grey_r = grey_l, grey_r
        self.kernel = np.ones((opts.window_px, opts.window_px), np.uint8)
        integer = (not model.windowed and opts.aggregation != "adaptive"
                   and opts.prune_delta is None
                   and model.max_value is not None and model.max_value * opts.window_px ** 2 < 65535)
        self.dtype = np.uint16 if integer else np.float32

    @property
    def margin_px(self) -> int:
        """Rows of context a band needs on each side for its windows to be exact."""
        o = self.opts
        sizes = [o.window_px, o.census_px] + list(o.adaptive_windows_px)
        return sum(sizes) // 2 + 1

    def __call__(self, d: int, rows: slice = slice(None)) -> tuple[int, int, np.ndarray]:
        lo, hi, raw = self.model.slice(d, rows)
        o = self.opts
        if self.model.windowed:
            agg = raw
        elif o.aggregation == "adaptive":
            agg = self._adaptive(raw)
        else:
            if self.dtype == np.uint16:
                agg = box(raw, o.window_px, cv2.CV_16U)
            else:
                agg = box(raw.astype(np.float32, copy=False), o.window_px, cv2.CV_32F)
            if o.aggregation == "shiftable":
                agg = cv2.erode(agg, self.kernel, borderType=cv2.BORDER_REPLICATE)
        if o.prune_delta is not None:
            diff = cv2.absdiff(self.grey_l[rows, lo:hi], self.grey_r[rows, lo - d:hi - d])
            agg = agg.astype(np.float32, copy=False) if agg.dtype != np.float32 else agg
            agg[diff >= o.prune_delta] = np.inf
        return lo, hi, agg

    def _adaptive(self, raw: np.ndarray) -> np.ndarray:
        """Seed 001: min over window sizes of ``(mean + std) * (1 - bias * rank)``."""
        o = self.opts
        err = raw.astype(np.float32)
        if self.model.__class__.__name__ == "SquaredDiff":
            err = np.sqrt(err)  # work on |L - R| for both SAD and SSD inputs
        err_sq = err * err
        sizes = sorted(o.adaptive_windows_px)
        best = None
        for rank, w in enumerate(sizes):
            mean = box(err, w, normalize=True)
            var = np.maximum(box(err_sq, w, normalize=True) - mean * mean, 0)
            weight = 1.0 - o.adaptive_bias * (rank / max(len(sizes) - 1, 1))
            c = (mean + np.sqrt(var)) * weight
            best = c if best is None else np.minimum(best, c)
        return best


def _winners(agg_fn, h: int, w: int, dmin: int, dmax: int, dtype, want_second: bool):
    """Stream WTA over ``dmin <= d < dmax`` with cv2 element-wise ops on the valid columns.

    Returns the best disparity index, its cost, the costs at index - 1 and + 1, the second best
    (non-adjacent, if ``want_second``; else None) and the right view's best index. Costs equal to
    ``worst`` (dtype max or inf) mean "no candidate".
    """
    n = dmax - dmin
    worst = np.inf if dtype == np.float32 else np.iinfo(dtype).max
    idx_t = np.uint8 if n <= 256 else np.uint16
    best = np.full((h, w), worst, dtype)
    c_minus = np.full((h, w), worst, dtype)
    c_plus = np.full((h, w), worst, dtype)
    idx = np.zeros((h, w), idx_t)
    best_r = np.full((h, w), worst, dtype)
    idx_r = np.zeros((h, w), idx_t)
    prev = np.full((h, w), worst, dtype)
    second = np.full((h, w), worst, dtype) if want_second else None

    def set_index(index_view, mask, i):
        if n <= 256:
            cv2.max(index_view, cv2.bitwise_and(mask, int(i)), dst=index_view)
        else:
            np.copyto(index_view, i, where=mask.view(bool))

    for i in range(n):
        d = dmin + i
        lo, hi, agg = agg_fn(d)
        agg = agg.astype(dtype, copy=False)
        cols = slice(lo, hi)
        b, im, cm, cp = best[:, cols], idx[:, cols], c_minus[:, cols], c_plus[:, cols]
        new = cv2.compare(agg, b, cv2.CMP_LT)
        if want_second:
            s_v = second[:, cols]
            not_adj = im != i - 1
            cand = np.where(new.view(bool), np.where(not_adj, b, cm),
                            np.where(not_adj, agg, worst))
            np.minimum(s_v, cand, out=s_v)
        cv2.copyTo(prev[:, cols], new, cm)
        cv2.min(b, agg, dst=b)
        set_index(im, new, i)
        if i > 0:  # pixels whose best stayed at i - 1 see their upper neighbour now
            cv2.copyTo(agg, cv2.compare(im, i - 1, cv2.CMP_EQ), cp)
        # right view: right pixel x - d sees the same cost
        br, ir = best_r[:, lo - d:hi - d], idx_r[:, lo - d:hi - d]
        new_r = cv2.compare(agg, br, cv2.CMP_LT)
        cv2.min(br, agg, dst=br)
        set_index(ir, new_r, i)
        prev[:, cols] = agg
    return idx, best, c_minus, c_plus, second, idx_r, worst


def _banded_winners(agg, h, w, dmin, dmax, want_second, threads):
    """:func:`_winners` on horizontal bands in parallel threads (cv2 and numpy release the GIL).

    Each band is matched with ``agg.margin_px`` extra rows above and below so that its windows
    see the same pixels as on the whole image; only its own rows are kept.
    """
    n_bands = max(1, min(threads, h // (4 * agg.margin_px)))
    edges = np.linspace(0, h, n_bands + 1).astype(int)

    def run(k):
        a, b = edges[k], edges[k + 1]
        ea, eb = max(0, a - agg.margin_px), min(h, b + agg.margin_px)
        rows = slice(ea, eb)
        out = _winners(lambda d: agg(d, rows), eb - ea, w, dmin, dmax, agg.dtype, want_second)
        inner = slice(a - ea, b - ea)
        return [x[inner] if isinstance(x, np.ndarray) else x for x in out]

    if n_bands == 1:
        return run(0)
    with ThreadPoolExecutor(n_bands) as pool:
        parts = list(pool.map(run, range(n_bands)))
    merged = [np.concatenate([p[j] for p in parts]) if isinstance(parts[0][j], np.ndarray)
              else parts[0][j] for j in range(len(parts[0]))]
    return merged


def _scanline_fill(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each invalid pixel takes the lower of its nearest valid left and right row neighbours."""
    h, w = disp.shape
    cols = np.arange(w, dtype=np.int32)
    left_idx = np.maximum.accumulate(np.where(valid, cols, np.int32(-1)), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, np.int32(w))[:, ::-1], axis=1)[:, ::-1]
    padded = np.concatenate([disp, np.full((h, 1), np.inf, np.float32)], axis=1)  # col w = none
    from_l = np.take_along_axis(padded, np.where(left_idx < 0, w, left_idx), axis=1)
    from_r = np.take_along_axis(padded, right_idx, axis=1)
    return np.where(valid, disp, np.minimum(from_l, from_r)).astype(np.float32)


def match(left: np.ndarray, right: np.ndarray, min_disp: int, max_disp: int,
          opts: MatchOptions = MatchOptions(), threads: int | None = None) -> MatchResult:
    """Disparity of the left view of a rectified pair, searched over ``min_disp <= d < max_disp``.

    Parameters
    ----------
    left, right : (H, W) or (H, W, 3) uint8 images of the same size (BGR).
    min_disp, max_disp : search range in px; left ``x`` matches right ``x - d``.
    opts : :class:`MatchOptions`.
    threads : row bands matched in parallel (default: ``cv2.getNumThreads()``); results do not
        depend on it.

    Returns
    -------
    MatchResult
    """
    problem = opts.check()
    if problem:
        raise ValueError(problem)
    if left.shape != right.shape:
        raise ValueError(f"left and right differ in shape: {left.shape} vs {right.shape}")
    if max_disp <= min_disp:
        raise ValueError(f"max_disp ({max_disp}) must be above min_disp ({min_disp})")
    h, w = left.shape[:2]
    threads = threads or max(1, cv2.getNumThreads())
    grey_l, grey_r = to_grey(left), to_grey(right)
    use_colour = opts.colour and opts.cost in ("sad", "ssd") and left.ndim == 3
    src_l, src_r = (left, right) if use_colour else (grey_l, grey_r)
    model = make_cost(opts.cost, src_l, src_r, window_px=opts.window_px, census_px=opts.census_px)
    agg = _Aggregator(model, opts, grey_l, grey_r)
    idx, best, c_minus, c_plus, second, idx_r, worst = _banded_winners(
        agg, h, w, min_disp, max_disp, want_second=opts.uniqueness > 0, threads=threads)
    matched = best != worst
    d_int = idx.astype(np.float32) + np.float32(min_disp)
    if opts.lr_check_px is not None:
        xr = np.arange(w)[None, :] - d_int.astype(np.int64)
        inside = (xr >= 0) & (xr < w)
        rows = np.broadcast_to(np.arange(h)[:, None], (h, w))
        d_r = idx_r[rows, np.clip(xr, 0, w - 1)].astype(np.float32) + np.float32(min_disp)
        matched &= inside & (np.abs(d_r - d_int) <= opts.lr_check_px)
    best, c_minus, c_plus = (a.astype(np.float32) for a in (best, c_minus, c_plus))
    if second is not None:
        matched &= best < second.astype(np.float32) * np.float32(1 - opts.uniqueness)
    # parabola through (d-1, d, d+1); the curvature relative to the neighbours' costs is the
    # confidence (0: flat cost curve, 1: neighbours much worse than the winner)
    have_nb = (c_minus != worst) & (c_plus != worst) & matched
    c_minus, c_plus, best = (np.where(have_nb, a, 0) for a in (c_minus, c_plus, best))
    curv = (c_minus + c_plus - 2 * best).astype(np.float32)
    denom = np.where(have_nb, c_minus + c_plus, 1).astype(np.float32)
    conf = np.clip(curv / np.maximum(denom, np.float32(1e-6)), 0, 1).astype(np.float32)
    disp = d_int
    if opts.subpixel:
        ok = curv > 0
        off = np.where(ok, (c_minus - c_plus) / (2 * np.where(ok, curv, 1)), 0)
        disp = d_int + np.clip(off, -0.5, 0.5).astype(np.float32)
    conf[~matched] = 0
    disp = np.where(matched, disp, np.inf).astype(np.float32)
    filled = np.zeros_like(matched)
    if opts.fill:
        dense = _scanline_fill(disp, matched)
        filled = ~matched & np.isfinite(dense)
        disp = dense
    if opts.median_px in (3, 5):
        valid = np.isfinite(disp)
        med = cv2.medianBlur(np.where(valid, disp, 0).astype(np.float32), opts.median_px)
        disp = np.where(valid, med, np.inf).astype(np.float32)
    return MatchResult(disparity=disp, confidence=conf, matched=matched, filled=filled)
