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
4. winner-take-all, streamed over disparities: a running best, the costs of the best's two
   neighbours (for the sub-pixel parabola) and, for the uniqueness ratio, the best non-adjacent
   second cost are kept, never the cost volume. The right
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
from functools import partial

import cv2
import numpy as np

from .costs import SquaredDiff, box, make_cost, pad_for_range, to_grey, valid_columns
from .match_options import AGGREGATIONS, MatchOptions  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class MatchResult:
    """Disparity (float32 px, inf = none), confidence (float32 [0, 1]) and the raw parts."""

    disparity: np.ndarray
    confidence: np.ndarray
    matched: np.ndarray      # bool: estimate from matching (before any fill)
    filled: np.ndarray       # bool: estimate from the scanline fill


class _Aggregator:
    """Turns a cost model's slices into full-width aggregated costs (lower is better).

    Columns whose partner lies outside the right image get the dtype's worst value.
    """

    def __init__(self, model, opts: MatchOptions, grey_l: np.ndarray, grey_r: np.ndarray,
                 d_range: tuple[int, int]):
        self.model, self.opts = model, opts
        self.grey_l = grey_l
        self.grey_r, self.offset = pad_for_range(grey_r, *d_range)
        self.width = grey_l.shape[1]
        self.kernel = np.ones((opts.window_px, opts.window_px), np.uint8)
        # uint16 sums when they cannot overflow: half the memory traffic of float32
        integer = (not model.windowed and opts.aggregation != "adaptive"
                   and opts.prune_delta is None and model.max_value is not None
                   and model.max_value * opts.window_px ** 2 < 65535)
        self.dtype = np.uint16 if integer else np.float32
        self.worst = np.iinfo(np.uint16).max if integer else np.inf

    @property
    def margin_px(self) -> int:
        """Rows of context a band needs on each side for its windows to be exact."""
        o = self.opts
        window = max(o.adaptive_windows_px) if o.aggregation == "adaptive" else o.window_px
        if o.aggregation == "shiftable":
            window = 2 * window - 1  # the min filter reaches one more window
        return window // 2 + (o.census_px // 2 if o.cost == "census" else 0) + 1

    def __call__(self, d: int, rows: slice = slice(None)) -> np.ndarray:
        raw = self.model.slice(d, rows)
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
        agg = agg.astype(self.dtype, copy=False)
        if o.prune_delta is not None:
            start = self.offset - d
            diff = cv2.absdiff(self.grey_l[rows], self.grey_r[rows, start:start + self.width])
            agg[diff >= o.prune_delta] = self.worst
        lo, hi = valid_columns(self.width, d)
        agg[:, :lo] = self.worst
        agg[:, hi:] = self.worst
        return agg

    def _adaptive(self, raw: np.ndarray) -> np.ndarray:
        """Seed 001: min over window sizes of ``(mean + std) * (1 - bias * rank)``."""
        o = self.opts
        err = raw.astype(np.float32)
        if isinstance(self.model, SquaredDiff):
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


def _winners(agg_fn, h: int, w: int, dmin: int, dmax: int, dtype, worst, want_second: bool):
    """Stream WTA over ``dmin <= d < dmax`` with cv2 element-wise ops on full-width slices.

    One slice of look-ahead gives the winner's upper neighbour without a second pass. Returns
    the best disparity index, its cost, the costs at index - 1 and + 1, the second best
    (non-adjacent, if ``want_second``; else None) and the right view's best index. A cost equal
    to ``worst`` means "no candidate".
    """
    n = dmax - dmin
    idx_t = np.uint8 if n <= 256 else np.uint16
    best = np.full((h, w), worst, dtype)
    c_minus = np.full((h, w), worst, dtype)
    c_plus = np.full((h, w), worst, dtype)
    idx = np.zeros((h, w), idx_t)
    best_r = np.full((h, w), worst, dtype)
    idx_r = np.zeros((h, w), idx_t)
    second = np.full((h, w), worst, dtype) if want_second else None
    none = np.full((h, w), worst, dtype)

    def set_index(index, mask, i):
        if n <= 256:
            cv2.max(index, cv2.bitwise_and(mask, int(i)), dst=index)
        else:
            np.copyto(index, i, where=mask.view(bool))

    prev, cur = none, agg_fn(dmin)
    for i in range(n):
        d = dmin + i
        nxt = agg_fn(d + 1) if i + 1 < n else none
        new = cv2.compare(cur, best, cv2.CMP_LT)
        if want_second:
            # second best excludes the best's neighbours: a new winner demotes the old best
            # (or, if adjacent, the old best's lower neighbour); a loser competes unless adjacent
            not_adj = idx != i - 1
            newb = new.view(bool)
            cand = np.where(newb, np.where(not_adj, best, c_minus), np.where(not_adj, cur, worst))
            np.minimum(second, cand, out=second)
        cv2.copyTo(prev, new, c_minus)
        cv2.copyTo(nxt, new, c_plus)
        cv2.min(best, cur, dst=best)
        set_index(idx, new, i)
        # right view: right pixel x - d sees the cost of left pixel x
        lo, hi = valid_columns(w, d)
        if hi > lo:
            c, br, ir = cur[:, lo:hi], best_r[:, lo - d:hi - d], idx_r[:, lo - d:hi - d]
            new_r = cv2.compare(c, br, cv2.CMP_LT)
            cv2.min(br, c, dst=br)
            set_index(ir, new_r, i)
        prev, cur = cur, nxt
    return idx, best, c_minus, c_plus, second, idx_r


def _banded(agg, h, w, dmin, dmax, want_second, threads, finish):
    """:func:`_winners` and ``finish`` on horizontal bands in parallel threads.

    cv2 and numpy release the GIL, so bands run concurrently. Each band is matched with
    ``agg.margin_px`` extra rows above and below so that its windows see the same pixels as on
    the whole image; only its own rows are kept and passed to ``finish`` (which must work row by
    row). Returns ``finish``'s arrays concatenated over the bands.
    """
    n_bands = max(1, min(threads, h // (4 * agg.margin_px)))
    edges = np.linspace(0, h, n_bands + 1).astype(int)

    def run(k):
        a, b = edges[k], edges[k + 1]
        ea, eb = max(0, a - agg.margin_px), min(h, b + agg.margin_px)
        rows = slice(ea, eb)
        out = _winners(lambda d: agg(d, rows), eb - ea, w, dmin, dmax, agg.dtype, agg.worst,
                       want_second)
        inner = slice(a - ea, b - ea)
        return finish(*[x[inner] if x is not None else None for x in out])

    if n_bands == 1:
        return run(0)
    with ThreadPoolExecutor(n_bands) as pool:
        parts = list(pool.map(run, range(n_bands)))
    return tuple(np.concatenate([p[j] for p in parts]) for j in range(len(parts[0])))


def _scanline_fill(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each invalid pixel takes the lower of its nearest valid left and right row neighbours."""
    h, w = disp.shape
    cols = np.arange(w, dtype=np.int32)
    left_idx = np.maximum.accumulate(np.where(valid, cols, np.int32(-1)), axis=1)
    right_idx = np.minimum.accumulate(np.where(valid, cols, np.int32(w))[:, ::-1], axis=1)[:, ::-1]
    holes = np.flatnonzero(~valid)
    rows = holes // w
    # one padding column per row (index w) stands for "no valid neighbour on this side"
    padded = np.concatenate([disp, np.full((h, 1), np.inf, np.float32)], axis=1).ravel()
    li, ri = left_idx.ravel()[holes], right_idx.ravel()[holes]
    from_l = padded[rows * (w + 1) + np.where(li < 0, w, li)]
    from_r = padded[rows * (w + 1) + ri]
    out = disp.copy()
    out.ravel()[holes] = np.minimum(from_l, from_r)
    return out


def _refine(idx, best, c_minus, c_plus, second, idx_r, *, opts, min_disp, worst):
    """Left-right check, uniqueness, sub-pixel, confidence and the scanline fill (row-local)."""
    h, w = idx.shape
    matched = best != worst
    if opts.lr_check_px is not None:
        idx_i = idx.astype(np.int32)
        xr = np.arange(w, dtype=np.int32) - idx_i - np.int32(min_disp)  # right column of x
        inside = (xr >= 0) & (xr < w)
        np.clip(xr, 0, w - 1, out=xr)
        xr += np.arange(0, h * w, w, dtype=np.int32)[:, None]  # flat index of (y, xr)
        d_r = idx_r.ravel()[xr].astype(np.int32)
        matched &= inside & (np.abs(d_r - idx_i) <= opts.lr_check_px)
    best, c_minus, c_plus = (a.astype(np.float32) for a in (best, c_minus, c_plus))
    if second is not None:
        matched &= best < second.astype(np.float32) * np.float32(1 - opts.uniqueness)
    # parabola through (d-1, d, d+1); the curvature relative to the neighbours' costs is the
    # confidence (0: flat cost curve, 1: neighbours much worse than the winner)
    zero = ~(matched & (c_minus != worst) & (c_plus != worst))
    for arr in (best, c_minus, c_plus):
        np.copyto(arr, 0, where=zero)  # (copyto is much faster than boolean indexing)
    total = c_minus + c_plus
    curv = total - 2 * best
    conf = curv / np.maximum(total, np.float32(1e-6))
    np.clip(conf, 0, 1, out=conf)
    disp = idx.astype(np.float32)
    disp += np.float32(min_disp)
    if opts.subpixel:
        off = (c_minus - c_plus) / (2 * np.maximum(curv, np.float32(1e-6)))
        np.copyto(off, 0, where=curv <= 0)
        np.clip(off, -0.5, 0.5, out=off)
        disp += off
    rejected = ~matched
    np.copyto(conf, 0, where=rejected)
    np.copyto(disp, np.inf, where=rejected)
    filled = np.zeros_like(matched)
    if opts.fill:
        dense = _scanline_fill(disp, matched)
        filled = rejected & np.isfinite(dense)
        disp = dense
    return disp, conf, matched, filled


def speckles(disp: np.ndarray, valid: np.ndarray, min_disp: float, max_px: int) -> np.ndarray:
    """Pixels of ``valid`` in connected regions of at most ``max_px`` pixels whose disparity
    differs from every neighbour outside the region by more than 1 px (``cv2.filterSpeckles``
    on 1/16 px fixed point; invalid pixels are no region)."""
    fixed = np.where(valid, np.round((disp - min_disp + 1) * 16), 0)
    fixed = np.clip(fixed, 0, np.iinfo(np.int16).max).astype(np.int16)
    cv2.filterSpeckles(fixed, 0, int(max_px), 16)
    return valid & (fixed == 0)


def valid_median(disp: np.ndarray, k: int) -> np.ndarray:
    """k x k median of the finite disparities around each finite pixel; holes stay holes.

    Holes enter ``cv2.medianBlur`` as +-1e6 in a checkerboard pattern, so a window's holes add
    about as many values above as below its valid ones and leave their median in place (within
    half a rank); where holes outnumber the valid values the pixel keeps its own disparity.
    (Holes counted as 0, as before, pulled the median down wherever a window held some: on the
    demo floor, where the left-right check rejects about half of the pixels, a -0.04 px bias,
    -0.5 mm at Z = 1.2 m.)
    """
    holes = ~np.isfinite(disp)
    big = np.float32(1e6)
    # (y + x) odd, from the parities of y and x (no full-size int64 sum: 96 MB at 6 MP)
    checker = (np.arange(disp.shape[0])[:, None] % 2) != (np.arange(disp.shape[1]) % 2)
    med = cv2.medianBlur(np.where(holes, np.where(checker, big, -big), disp).astype(np.float32),
                         k)
    out = np.where(np.abs(med) < big / 2, med, disp)
    out[holes] = np.inf
    return out.astype(np.float32, copy=False)


def check_inputs(opts, left: np.ndarray, right: np.ndarray, min_disp: int, max_disp: int):
    """ValueError (one line) for invalid options, a pair of different shapes or an empty range;
    ``opts`` has a ``check()`` returning a problem or None."""
    problem = opts.check()
    if problem:
        raise ValueError(problem)
    if left.shape != right.shape:
        raise ValueError(f"left and right differ in shape: {left.shape} vs {right.shape}")
    if max_disp <= min_disp:
        raise ValueError(f"max_disp ({max_disp}) must be above min_disp ({min_disp})")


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
    check_inputs(opts, left, right, min_disp, max_disp)
    h, w = left.shape[:2]
    threads = threads or max(1, cv2.getNumThreads())
    grey_l, grey_r = to_grey(left), to_grey(right)
    use_colour = opts.colour and opts.cost in ("sad", "ssd") and left.ndim == 3
    src_l, src_r = (left, right) if use_colour else (grey_l, grey_r)
    d_range = (min_disp, max_disp)
    model = make_cost(opts.cost, src_l, src_r, d_range, window_px=opts.window_px,
                      census_px=opts.census_px)
    agg = _Aggregator(model, opts, grey_l, grey_r, d_range)
    finish = partial(_refine, opts=opts, min_disp=min_disp, worst=agg.worst)
    disp, conf, matched, filled = _banded(agg, h, w, min_disp, max_disp, opts.uniqueness > 0,
                                          threads, finish)
    if opts.median_px:
        disp = valid_median(disp, opts.median_px)
    if opts.refine != "parabola":   # matched pixels only; filled ones stay as the fill made them
        from .refine import refine_matches

        refined = refine_matches(opts.refine, grey_l, grey_r, np.where(matched, disp, np.inf))
        dropped = matched & ~np.isfinite(refined)       # lk-strict
        disp = np.where(matched, refined, disp).astype(np.float32)
        matched = matched & ~dropped
        conf = np.where(dropped, np.float32(0), conf)
    return MatchResult(disparity=disp, confidence=conf, matched=matched, filled=filled)


def drop_speckles(disparity: np.ndarray, confidence: np.ndarray | None, min_disp: float,
                  max_px: int):
    """``disparity`` (and ``confidence``, 0 there) without the matched regions of at most
    ``max_px`` pixels that differ from all their neighbours by more than 1 px
    (:func:`workflow.core.matching.speckles`; inf = unmatched).

    Random matches on an untextured wall form such islands (each a few pixels of one disparity
    among neighbours of others); a real surface forms large regions whose neighbours change by
    under 1 px. Regions of ``max_px`` and fewer are taken as noise (docs/planefill.md).
    """
    drop = speckles(disparity, np.isfinite(disparity), min_disp, max_px)
    if not drop.any():
        return disparity, confidence
    disparity = np.where(drop, np.float32(np.inf), disparity).astype(np.float32)
    if confidence is not None:
        confidence = np.where(drop, np.float32(0), confidence).astype(np.float32)
    return disparity, confidence
