"""Semi-global matching (Hirschmueller 2008) on a census cost, in two sweeps per row band.

The image is cut into row bands; each band is swept twice. For each row the census Hamming
cost ``C(x, d)`` of every left pixel against the right pixel ``x - d`` is computed; the top-down
sweep runs the vertical and the two downward diagonal paths (from the previous row's path costs,
kept for one row) and keeps their sum for the band's rows (band rows x W x D int16); the
bottom-up sweep adds the three upward paths and the two horizontal paths along the row: the
eight paths of the paper. Paths from above only (OpenCV SGBM's single-pass five) lag behind a
surface slanted in y and bias its disparity towards the rows above (docs/matching.md).

Each path ``r`` follows the paper's recursion

    L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d +- 1) + P1, min_k L_r(p-r, k) + P2')
                - min_k L_r(p-r, k)

with ``P2' = max(P1 + 1, P2 * T / (T + |I(p) - I(p-r)|))``: a smaller jump penalty across an
intensity edge, where depth edges are likely (``T`` = ``p2_gradient_gl``, 0 = constant P2).

From ``S`` of each row the winner ``d*`` is taken (winner-take-all over the disparities whose
partner lies inside the right image), with the quantities the confidence measures need:

* the best non-adjacent cost ``c2`` (peak ratio / uniqueness: ``(c2 - c1) / c2``),
* the curvature ``(S(d*-1) + S(d*+1) - 2 S(d*)) / (S(d*-1) + S(d*+1))`` (the sweep's ``disp_sub``
  is its parabola; :func:`finish` uses :func:`subpixel`, a fit on the census cost),
* the right view's winner from the same sums (the right pixel ``x - d`` sees ``S(x, d)``), for
  the left-right difference.

The census codes of both images (up to 63 bits: one uint64 per pixel) are the only H x W
intermediate besides the outputs and the bands' downward sums. The inner loops are compiled with numba (``cache=True``).

:func:`finish` then rejects (``inf``) what cannot be trusted: a left-right difference above
``lr_check_px``, a peak ratio at most ``uniqueness``, a census cost above ``max_cost_frac`` of the
bits, and unmatchable flat surfaces (no intensity step in the pixel's row above a few noise
deviations, 5 x 5 census cost near what unrelated codes of the window's bit density cost, and a
low mean peak ratio over the region) and blank regions (no horizontal signal above the
image's own noise in the census window, :func:`horizontal_snr`, and a low mean peak ratio over
the connected region, also once the ratio is judged as if the region's codes cost at every
disparity what noise's do, :func:`data_peak`; and tall row-aligned regions, blank along the rows
and structured across them, whose codes cannot tell the winner from 2 px away,
:mod:`~workflow.core.along_row`) together with every pixel whose census window reaches them; then a
speckle filter and a median over the matched pixels (docs/matching.md).
"""

from __future__ import annotations

import numpy as np

# numba through sgm_kernels, which imports it without scipy.linalg
from .sgm_kernels import _census, _popcount, njit, prange

#: Largest census window bit count (one uint64 per pixel).
MAX_CENSUS_BITS = 63
#: Side of the opening that drops stray unmatchable pixels (:func:`finish`).
_OPEN_PX = 5


def census_codes(grey: np.ndarray, half_w: int, half_h: int) -> np.ndarray:
    """Census code of each pixel: one bit per window neighbour darker than the centre.

    ``grey`` is (H, W) uint8; the window is ``2 half_w + 1`` wide and ``2 half_h + 1`` high
    (at most 63 neighbours); borders are replicated. Returns (H, W) uint64.
    """
    import cv2

    pad = cv2.copyMakeBorder(grey, half_h, half_h, half_w, half_w, cv2.BORDER_REPLICATE)
    return _census(np.ascontiguousarray(grey), pad, half_w, half_h)


#: Rows of a band's warm-up above its first row: its vertical and diagonal paths start there.
WARMUP_ROWS = 16


def band_edges(h: int) -> np.ndarray:
    """Row bands of an image ``h`` rows high: at least 64 rows each, at most 16 bands (fixed by
    ``h`` alone, so the result does not depend on the thread count)."""
    n = max(1, min(16, h // 64))
    return np.linspace(0, h, n + 1).astype(np.int64)


#: Bytes of the bands' buffers of downward sums that may be held at once (a band's buffer is
#: its rows x W x D int16); beyond it bands run one at a time, each split among the threads.
SWEEP_BUDGET_BYTES = 384 * 2**20


def _usable_threads(threads: int) -> int:
    """numba's thread count, at most the CPUs this process may run on (numba's default
    count): a band split among more threads than cores waits for descheduled threads at
    every block."""
    import numba

    return max(1, min(threads, numba.config.NUMBA_DEFAULT_NUM_THREADS))


def sgm_sweep(code_l, code_r, grey, d_min, n_disp, n_bits, p1, p2, t_gl, edges, warmup,
              budget_bytes=None):
    """SGM over row bands ``[edges[i], edges[i + 1])`` (see :mod:`workflow.core.sgm_kernels`).

    Returns ``(disp_int, disp_sub, peak, curv, lr_diff)`` as (H, W) arrays: the winning
    disparity index (int16, -1 where no disparity is inside the right image), the sub-pixel
    disparity (float32, ``d_min`` added; inf where none), the peak ratio ``(c2 - c1) / c2``
    (float32; 0 where there is no non-adjacent competitor), the curvature of ``S`` at the winner
    (float32 in [0, 1]) and ``|d_left - d_right|`` (float32, inf where the right partner has
    no candidate). The bands run in parallel in groups whose buffers of downward sums stay
    within ``budget_bytes`` (None: :data:`SWEEP_BUDGET_BYTES`); the result does not depend on
    the grouping or the thread count.
    """
    import numba

    from .sgm_kernels import sweep_band_rows, sweep_bands

    h, w = code_l.shape
    disp_int = np.full((h, w), -1, np.int16)
    disp_sub = np.full((h, w), np.inf, np.float32)
    peak = np.zeros((h, w), np.float32)
    curv = np.zeros((h, w), np.float32)
    lr_diff = np.full((h, w), np.inf, np.float32)
    edges = np.asarray(edges, np.int64)
    n_bands = len(edges) - 1
    outs = (disp_int, disp_sub, peak, curv, lr_diff)
    scalars = (int(d_min), int(n_disp), int(n_bits), int(p1), int(p2), int(t_gl))
    budget_bytes = SWEEP_BUDGET_BYTES if budget_bytes is None else budget_bytes
    band_bytes = 2 * w * n_disp * int(np.max(np.diff(edges)))
    group = max(1, min(n_bands, budget_bytes // max(band_bytes, 1)))
    threads = _usable_threads(numba.get_num_threads())
    if group >= min(n_bands, threads):
        # a buffer of downward sums per thread, reused for each of its bands
        downs = np.empty((min(n_bands, threads), w * int(np.max(np.diff(edges))), n_disp),
                         np.int16)
        sweep_bands(code_l, code_r, grey, *scalars, edges, int(warmup), *outs, downs)
        del downs
    else:
        # fewer bands fit than there are threads: one band at a time, split among them
        # each thread a column chunk; it recomputes ``ghost`` columns either side and so runs
        # ``ghost`` rows without waiting for the others (fewer waits: the chunk's width / 8)
        n_chunks = max(1, min(w // 64, threads))
        x_edges = np.linspace(0, w, n_chunks + 1).astype(np.int64)
        ghost = int(np.clip(w // n_chunks // 8, 8, 64))
        before = numba.get_num_threads()
        numba.set_num_threads(min(before, n_chunks))      # no thread without a chunk
        down = np.empty((w * int(np.max(np.diff(edges))), n_disp), np.int16)
        try:
            for b in range(n_bands):
                sweep_band_rows(code_l, code_r, grey, *scalars, max(0, edges[b] - warmup),
                                edges[b], edges[b + 1], min(h, edges[b + 1] + warmup),
                                x_edges, ghost, *outs, down)
        finally:
            numba.set_num_threads(before)
    return disp_int, disp_sub, peak, curv, lr_diff


@njit(cache=True, inline="always")
def _window_column(code_l, code_r, y0, y1, xx, d):
    """Hamming sum and count of column ``xx`` over the rows ``[y0, y1)`` at disparity ``d``
    (0, 0 where ``xx`` or its partner lies outside the images)."""
    w = code_l.shape[1]
    if not (0 <= xx < w and 0 <= xx - d < w):
        return 0, 0
    total = 0
    for yy in range(y0, y1):
        total += _popcount(code_l[yy, xx] ^ code_r[yy, xx - d])
    return total, y1 - y0


@njit(cache=True, parallel=True)
def match_cost(code_l, code_r, disp_int, d_min, half):
    """Mean census Hamming cost (bits) of a ``2 half + 1`` square around each pixel, every
    pixel of the window compared at the centre's disparity (``disp_int`` index, -1 = none: inf).

    A match on pure noise costs about half the bits at every disparity; a true match on texture
    far less. Pixels of the window whose partner falls outside the right image are skipped.
    A pixel whose winner is its left neighbour's slides that neighbour's integer sum and count
    by one column (the same mean exactly, 2 half + 1 distances instead of its square).
    """
    h, w = code_l.shape
    out = np.full((h, w), np.inf, np.float32)
    for yu in prange(h):
        y = np.int64(yu)
        y0, y1 = max(0, y - half), min(h, y + half + 1)
        last = np.int64(-1)          # the winner whose sums ``total``, ``n`` are of pixel x - 1
        total = np.int64(0)
        n = np.int64(0)
        for x in range(w):
            di = np.int64(disp_int[y, x])
            if di < 0:
                last = -1
                continue
            d = d_min + di
            if di == last:                      # the column out, the column in
                t_out, n_out = _window_column(code_l, code_r, y0, y1, x - 1 - half, d)
                t_in, n_in = _window_column(code_l, code_r, y0, y1, x + half, d)
                total += t_in - t_out
                n += n_in - n_out
            else:
                total = 0
                n = 0
                for xx in range(x - half, x + half + 1):
                    t, c = _window_column(code_l, code_r, y0, y1, xx, d)
                    total += t
                    n += c
            last = di
            if n:
                out[y, x] = total / n
    return out


@njit(cache=True, parallel=True)
def match_cost_pair(code_l, code_r, disp_int, d_min, half):
    """:func:`match_cost` at the disparity indices ``disp_int - 1`` and ``disp_int + 1`` (-1
    where ``disp_int - 1`` is below 0 or ``disp_int`` is -1: inf) in one pass over the windows,
    which share their left codes; the same sums, counts and divisions as two calls."""
    h, w = code_l.shape
    lo_c = np.full((h, w), np.inf, np.float32)
    hi_c = np.full((h, w), np.inf, np.float32)
    for yu in prange(h):
        y = np.int64(yu)
        for x in range(w):
            di = disp_int[y, x]
            if di < 0:
                continue
            d = d_min + di
            t_lo = t_hi = 0
            n_lo = n_hi = 0
            for yy in range(max(0, y - half), min(h, y + half + 1)):
                for xx in range(max(0, x - half), min(w, x + half + 1)):
                    c = code_l[yy, xx]
                    xr = xx - d + 1                 # disparity d - 1
                    if 0 <= xr < w:
                        t_lo += _popcount(c ^ code_r[yy, xr])
                        n_lo += 1
                    xr = xx - d - 1                 # disparity d + 1
                    if 0 <= xr < w:
                        t_hi += _popcount(c ^ code_r[yy, xr])
                        n_hi += 1
            if di >= 1 and n_lo:
                lo_c[y, x] = t_lo / n_lo
            if n_hi:
                hi_c[y, x] = t_hi / n_hi
    return lo_c, hi_c


#: Most disparities :func:`mean_cost` averages over (evenly spaced over the search range).
MEAN_COST_SAMPLES = 32


def mean_cost(code_l, code_r, disp_int, d_min, n_disp, half, need):
    """Mean census Hamming cost (bits) of the ``2 half + 1`` square around each ``need`` pixel,
    averaged over the disparities at least 2 from its winner (``disp_int`` index) whose partner
    square lies inside the right image: what a wrong disparity typically costs there (inf
    where there is none, or the pixel is not needed). Half the bits on noise; near 0 where the
    codes are the same at every disparity (ties on a surface without noise). A mean, so every
    ``n_disp / MEAN_COST_SAMPLES``-th disparity (rounded up) stands for the others: the time
    stays that of at most :data:`MEAN_COST_SAMPLES` disparities whatever the search range.

    Computed as one integer sum per pixel (:func:`~workflow.core.sgm_kernels.mean_cost_rows`):
    a box sum of every pixel's cost summed over the samples, less the samples next to the
    winner. Row blocks run in parallel, one per thread, each a single parallel task (no
    per-disparity launches, which wait for descheduled threads on a loaded machine); the result
    does not depend on the block count."""
    import numba

    from .sgm_kernels import mean_cost_rows

    blocks = max(1, min(code_l.shape[0] // 8, _usable_threads(numba.get_num_threads())))
    stride = -(-int(n_disp) // MEAN_COST_SAMPLES)
    return mean_cost_rows(code_l, code_r, disp_int, int(d_min), int(n_disp), int(half),
                          np.ascontiguousarray(need, np.bool_), blocks, stride)


def data_peak(peak, cost5, typical, ref: float) -> np.ndarray:
    """The peak ratio a pixel would have if its census codes cost at least ``ref`` of the bits
    at every disparity but the winner's, as they do on noise (0.5).

    The peak ratio ``(c2 - c1) / c2`` compares the paths' margin ``c2 - c1`` with the
    aggregated cost, which is about 8 paths x the pixel's own census cost: where the codes cost
    little at every disparity (``typical``, from :func:`mean_cost`, a fraction of the bits),
    the same margin from outside reads as a high ratio although the pixel adds no evidence of
    its own. With ``q = cost5 / (1 - peak)`` (``c2`` per path and bit, ``cost5`` the winner's
    5 x 5 census cost) the ratio becomes ``peak q / (q + max(0, ref - typical))``; unchanged
    where ``typical`` >= ``ref``, ``ref`` 0: the plain peak ratio."""
    c = np.where(np.isfinite(cost5), cost5, 0.5).astype(np.float32)
    t = np.where(np.isfinite(typical), typical, ref).astype(np.float32)
    q = c / np.maximum(1 - peak, 1e-3)
    short = np.maximum(0, ref - t)
    del c, t
    num = peak * q          # peak q / max(q + short, 1e-6): the same float32 steps, in place
    num /= np.maximum(np.add(q, short, out=q), 1e-6, out=q)
    return np.where(short > 0, num, peak).astype(np.float32)


def noise_sigma(grey: np.ndarray) -> float:
    """Camera noise (grey levels) from the median absolute horizontal second difference.

    ``I(x-1) - 2 I(x) + I(x+1)`` of white noise of deviation sigma has deviation sqrt(6) sigma;
    the median (x 1.4826 for a normal deviation) ignores the minority of pixels on edges, so
    on mostly smooth images this is the noise; texture can only make it larger.
    """
    second = np.abs(second_difference(grey)[:, 1:-1])
    return float(1.4826 * _median(second, np.asarray(grey).dtype == np.uint8) / np.sqrt(6.0))


def _median(values: np.ndarray, integral: bool) -> np.float32:
    """``np.median`` of a float32 array; where ``integral`` (whole numbers 0 .. 1020, as the
    second differences of uint8 images are) from their histogram, with the same result (the
    middle value, or the float32 mean of the two middle ones) and no partition of the whole
    array (0.06-0.08 s at 6 MP)."""
    if not integral or not values.size:
        return np.median(values)
    counts = np.cumsum(np.bincount(values.astype(np.int32).ravel(), minlength=1))
    n = values.size
    lo = np.float32(np.searchsorted(counts, (n - 1) // 2 + 1))   # the ((n - 1) // 2)-th value
    hi = np.float32(np.searchsorted(counts, n // 2 + 1))         # the (n // 2)-th value
    return lo if n % 2 else np.float32((lo + hi) / np.float32(2))


#: Quietest fraction of an image's windows taken for its camera noise (:func:`horizontal_snr`)
#: and that quantile's ratio to the mean for windows of white noise (9 x 7 windows of Gaussian
#: noise of 0.6 to 4 grey levels, rounded to integers: 0.53 to 0.54).
NOISE_QUANTILE, NOISE_QUANTILE_RATIO = 0.01, 0.535


#: Side of a JPEG block (px): compression steps the intensity at its boundaries.
JPEG_BLOCK_PX = 8
#: Largest |second difference| (grey levels) counted when looking for the block grid.
GRID_CLIP_GL = 8.0
#: Quietest fraction of a JPEG image's windows whose block boundaries measure its noise.
GRID_NOISE_QUANTILE = 0.1


def second_difference(grey: np.ndarray) -> np.ndarray:
    """``I(x-1) - 2 I(x) + I(x+1)`` of each pixel (float32; 0 in the first and last column)."""
    g = grey.astype(np.float32)
    second = np.zeros_like(g)
    second[:, 1:-1] = g[:, :-2] - 2 * g[:, 1:-1] + g[:, 2:]
    return second


def block_grid(second: np.ndarray, ratio: float) -> int | None:
    """The column phase ``c`` of a JPEG block grid in an image of horizontal second differences
    ``second`` (as :func:`horizontal_snr` computes them), or None where there is none.

    Compression quantises each 8 x 8 block on its own, so the intensity steps at the block
    boundaries, between columns ``8k + c - 1`` and ``8k + c`` (``c`` = 0 unless the image was
    cropped), and the second differences centred on those two columns carry the step. The grid
    is present when the mean ``|second|`` (clipped at :data:`GRID_CLIP_GL`) of both boundary
    column phases is at least ``ratio`` times that of every other phase (texture and noise give
    every phase the same mean; an image resampled after compression, e.g. rectified, loses the
    grid); ``ratio`` 0: never.
    """
    if ratio <= 0 or second.shape[1] < 4 * JPEG_BLOCK_PX:
        return None
    # |second| clipped at GRID_CLIP_GL: texture's large differences would drown the steps
    a = np.minimum(np.abs(second[:, 1:-1]), GRID_CLIP_GL)
    phase = np.arange(1, second.shape[1] - 1) % JPEG_BLOCK_PX
    mean = np.array([float(a[:, phase == p].mean()) for p in range(JPEG_BLOCK_PX)])
    best, strength = None, 0.0
    for c in range(JPEG_BLOCK_PX):
        pair = [(c - 1) % JPEG_BLOCK_PX, c]
        others = np.delete(mean, pair)
        # the others' mean at least a quarter grey level: an image without noise (0 at
        # every phase) has no grid to find
        s = min(mean[pair]) / max(float(others.max()), 0.25)
        if s > strength:
            best, strength = c, s
    return best if strength >= ratio else None


def horizontal_snr(grey: np.ndarray, window: tuple[int, int],
                   grid_ratio: float = 0.0) -> np.ndarray:
    """Horizontal signal of each pixel's ``window`` (rows, columns) against the camera noise:
    the mean ``E`` of ``(I(x-1) - 2 I(x) + I(x+1))^2`` over the window, divided by what noise
    alone gives. That is estimated from the image's quietest windows: their ``E`` at the
    :data:`NOISE_QUANTILE` over :data:`NOISE_QUANTILE_RATIO` (at least 0.5 grey level^2, the
    rounding to integers), so about 1 where a window holds noise alone, whatever the camera
    and its JPEG, wherever at least a few percent of the image is untextured; on an image
    textured everywhere the estimate is too high, and such an image's weakest texture reads
    as noise.

    Only horizontal structure fixes a disparity, and a second difference ignores intensity that
    changes linearly, in x as in y (a lighting gradient), which no census comparison can place.

    Where :func:`block_grid` finds a JPEG block grid (``grid_ratio``), the two columns either
    side of each block boundary are left out of every window's signal: their steps are the
    compression's, fixed to the image and not to the scene, and a window whose only horizontal
    structure they are is blank; the noise comes from those columns (:func:`_snr_under_grid`).
    """
    import cv2

    g = grey.astype(np.float32)
    second = second_difference(g)
    k = (window[1], window[0])
    energy = cv2.blur(second * second, k, borderType=cv2.BORDER_REPLICATE)
    # windows with a saturated pixel (0 or 255: clipped, without noise) do not measure it
    clipped = cv2.blur(((grey == 0) | (grey == 255)).astype(np.float32), k,
                       borderType=cv2.BORDER_REPLICATE) > 0
    grid = block_grid(second, grid_ratio)
    if grid is not None:
        return _snr_under_grid(second, grid, k, clipped)
    sample = energy[~clipped] if (~clipped).any() else energy
    quiet = float(np.quantile(sample, NOISE_QUANTILE))
    return (energy / max(quiet / NOISE_QUANTILE_RATIO, 0.5)).astype(np.float32)


def _snr_under_grid(second, grid: int, k, clipped) -> np.ndarray:
    """:func:`horizontal_snr` of a JPEG image whose block boundaries lie between columns
    ``8k + grid - 1`` and ``8k + grid``.

    Signal: the mean squared second difference of the window's columns off the boundaries
    (a 9 wide window holds at least 6 of them). Noise: compression zeroes the noise of some
    smooth blocks and keeps it in others, so the quietest windows measure the quantiser, not
    the camera; but a block that lost its noise differs from its neighbours by it at their
    common boundary. The noise's energy is therefore the median boundary-column energy of the
    quietest :data:`GRID_NOISE_QUANTILE` of windows (off-boundary energy), at least 0.5 grey
    level^2 (the rounding)."""
    import cv2

    phase = np.arange(second.shape[1]) % JPEG_BLOCK_PX
    inside = ((phase != grid) & (phase != (grid - 1) % JPEG_BLOCK_PX)).astype(np.float32)
    inside = np.ascontiguousarray(np.broadcast_to(inside, second.shape))
    sq = second * second

    def mean_over(weight):
        return (cv2.blur(sq * weight, k, borderType=cv2.BORDER_REPLICATE)
                / np.maximum(cv2.blur(weight, k, borderType=cv2.BORDER_REPLICATE), 1e-6))

    energy, boundary = mean_over(inside), mean_over(1 - inside)
    use = ~clipped if (~clipped).any() else np.ones_like(clipped)
    quiet = energy <= float(np.quantile(energy[use], GRID_NOISE_QUANTILE))
    noise = float(np.median(boundary[quiet & use])) if (quiet & use).any() else 0.0
    return (energy / max(noise, 0.5)).astype(np.float32)


def row_texture(grey: np.ndarray, half: int = 1) -> np.ndarray:
    """Largest ``|I(x+1) - I(x-1)|`` within ``half`` columns of each pixel, in its own row
    (grey levels, float32).

    Only horizontal steps carry disparity information, and a row of its own: a pixel just
    above a textured object, on a flat wall, sees the object in its census window (and would
    take its disparity, "fattening") but has no step in its own row.
    """
    import cv2

    g = grey.astype(np.float32)
    step = np.zeros_like(g)
    step[:, 1:-1] = np.abs(g[:, 2:] - g[:, :-2])
    return cv2.dilate(step, np.ones((1, 2 * half + 1), np.uint8))


def semi_global(left: np.ndarray, right: np.ndarray, min_disp: int, max_disp: int,
                opts=None, after_sweep=None):
    """Disparity of the left view of a rectified pair by SGM, searched over ``[min, max)``.

    Returns ``(disparity, confidence)``: float32 (H, W), ``inf`` where rejected; confidence in
    [0, 1], 0 where rejected. A pixel is kept when its left-right difference, peak ratio,
    census cost, flat-surface and blank-surface tests pass
    :class:`~workflow.core.sgm_options.SgmOptions`, and
    it survives the optional speckle filter. ``after_sweep``: called (no arguments) between
    the sweep and the rejection tests, once the sweep's buffers are freed (the plane fill
    starts its work on the views there on large pairs).
    """
    from .matching import check_inputs
    from .sgm_options import SgmOptions

    opts = opts or SgmOptions()
    check_inputs(opts, left, right, min_disp, max_disp)
    raw = aggregate(left, right, min_disp, max_disp, opts)
    if after_sweep is not None:
        after_sweep()
    return finish(raw, opts)


def aggregate(left, right, min_disp, max_disp, opts) -> dict:
    """The SGM sweep and what the rejection tests need (depends on census size, P1, P2 only)."""
    from .costs import to_grey

    grey_l = np.ascontiguousarray(to_grey(left))
    grey_r = np.ascontiguousarray(to_grey(right))
    hw, hh = opts.census_width_px // 2, opts.census_height_px // 2
    code_l = census_codes(grey_l, hw, hh)
    code_r = census_codes(grey_r, hw, hh)
    d_int, disp, peak, _, lr = sgm_sweep(code_l, code_r, grey_l, int(min_disp),
                                            int(max_disp - min_disp), opts.census_bits,
                                            opts.p1_penalty, opts.p2_penalty,
                                            opts.p2_gradient_gl, band_edges(grey_l.shape[0]),
                                            WARMUP_ROWS)
    return {"grey": grey_l, "grey_r": grey_r, "code_l": code_l, "code_r": code_r,
            "d_int": d_int, "disp": disp, "peak": peak, "lr": lr, "min_disp": int(min_disp),
            "n_disp": int(max_disp - min_disp)}


def subpixel(raw: dict, cost5: np.ndarray, bits: float, refine: bool = True,
             fit: str = "parabola", window_px: int = 5, step_px: int = 1,
             centre_px: int = 0) -> np.ndarray:
    """Disparity from the SGM winner with a ``fit`` (:mod:`workflow.core.subpix`: parabola or
    equiangular) through the census cost of the ``window_px`` square (sampled every ``step_px``
    px, :mod:`workflow.core.subpix_kernels`) at the winner and its two neighbours (``cost5``:
    the 5 x 5 square's cost at the winner, a fraction of the ``bits``).

    Not the aggregated sum: next to its minimum that sum is the winner's plus at most P1 per
    path (the neighbours inherit it through the P1 term), so its parabola is flattened and
    pulled towards what the paths bring in; on a small curved object (the demo's 40 mm spheres,
    2 px of relief) that smooths the bump into the floor. Where a neighbour has no partner, or
    the three costs are not convex, the integer winner stays (the data give no sub-pixel
    minimum there); where a neighbour costs less than the winner the offset is clipped to half
    a pixel. ``refine`` False: the integer winner everywhere.

    ``centre_px`` > 0: the three costs are taken around the bottom of the square's cost basin
    that holds the winner (:func:`workflow.core.subpix_kernels.centred_costs`, at most
    ``centre_px`` from it) and the offset is clipped around that centre: where SGM's P1 holds a
    slanted surface on whole-pixel steps, the square's minimum can lie beyond a neighbour and a
    fit around the winner stops at the clip (d +- 0.5 px, a quarter of the matches on the real
    Bumblebee2 scenes). Off by default: where the square's cost and the paths disagree the paths
    were more often right (Middlebury, the real rig's flat board squares; docs/matching.md).
    """
    from .subpix import offset, valid

    d_int, d_min = raw["d_int"], raw["min_disp"]
    whole = np.where(d_int >= 0, np.float32(d_min) + d_int, np.float32(np.inf))
    if not refine:
        return whole.astype(np.float32)
    half = window_px // 2
    code_l, code_r = raw["code_l"], raw["code_r"]
    if centre_px > 0:
        from .subpix_kernels import centred_costs

        c, shift = centred_costs(code_l, code_r, d_int, d_min, raw["n_disp"], half, step_px,
                                 centre_px)
        cm, c0, cp = c / bits
        ok = valid(cm, c0, cp) & (d_int + shift > 0)
        off = offset(cm, c0, cp, fit)
        return np.where(ok, whole + shift + off, whole + shift).astype(np.float32)
    if step_px == 1:
        c0 = cost5 if half == 2 else match_cost(code_l, code_r, d_int, d_min, half) / bits
        c = match_cost_pair(code_l, code_r, d_int, d_min, half)
        cm, cp = c[0] / bits, c[1] / bits
    else:
        # the sparse square (the default): costs and fit in one parallel kernel; its numpy
        # form, sparse_costs + subpix.offset, gives the same bytes (tests/test_subpix*.py)
        from .subpix_kernels import sparse_offsets

        return sparse_offsets(code_l, code_r, d_int, d_min, half, step_px, np.float32(bits),
                              fit == "equiangular")
    ok = valid(cm, c0, cp) & (d_int > 0)
    off = offset(cm, c0, cp, fit)
    return np.where(ok, whole + off, whole).astype(np.float32)


def unrelated_cost(code_l, code_r, d_int, d_min: int, bits: float) -> np.ndarray:
    """Census cost (fraction of the bits) of two unrelated codes with the bit densities of the
    5 x 5 windows at each left pixel and at its partner at the winner: ``p_l (1 - p_r) +
    p_r (1 - p_l)``, half the bits for half-set codes (noise well above a grey level); lower
    where ties leave the codes nearly empty (flat surfaces, camera noise below a grey level)."""
    import cv2

    p_l = cv2.blur(np.bitwise_count(code_l).astype(np.float32) / bits, (5, 5))
    p_r = cv2.blur(np.bitwise_count(code_r).astype(np.float32) / bits, (5, 5))
    w = code_l.shape[1]
    xr = np.clip(np.arange(w)[None, :] - d_min - d_int.astype(np.int64), 0, w - 1)
    p_r = np.take_along_axis(p_r, xr, axis=1)
    return (p_l * (1 - p_r) + p_r * (1 - p_l)).astype(np.float32)


def flat_mean(values: np.ndarray, flat: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Mean of ``values`` over the ``flat`` pixels of the ``shape`` (rows, columns) window
    around each pixel (0 where the window holds none)."""
    import cv2

    f = flat.astype(np.float32)
    k = (shape[1], shape[0])
    num = cv2.blur(np.where(flat, values, 0).astype(np.float32), k,
                   borderType=cv2.BORDER_REPLICATE)
    den = cv2.blur(f, k, borderType=cv2.BORDER_REPLICATE)
    return np.where(den > 0, num / np.maximum(den, 1e-6), 0).astype(np.float32)


def low_peak_regions(mask: np.ndarray, peak: np.ndarray, limit: float) -> np.ndarray:
    """The connected regions (8-connected) of ``mask`` whose pixels' mean peak ratio is below
    ``limit``: judged as a whole, so that the band next to a textured object, where the paths
    bring in the object's disparity and agree, falls with the rest of the wall."""
    import cv2

    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    total = np.bincount(labels.ravel(), weights=peak.ravel().astype(np.float64), minlength=n)
    count = np.bincount(labels.ravel(), minlength=n)
    low = total < limit * np.maximum(count, 1)
    low[0] = False                                  # label 0: outside the mask
    return low[labels]


def finish(raw: dict, opts):
    """Rejection, speckle and median filters and the confidence from :func:`aggregate`'s output
    (see :func:`semi_global`)."""
    import cv2

    from .matching import speckles, valid_median

    min_disp, peak = raw["min_disp"], raw["peak"]
    bits = np.float32(opts.census_bits)
    cost5 = match_cost(raw["code_l"], raw["code_r"], raw["d_int"], min_disp, 2) / bits
    cost = cost5 if opts.cost_window_px == 5 else match_cost(
        raw["code_l"], raw["code_r"], raw["d_int"], min_disp, opts.cost_window_px // 2) / bits
    disp = subpixel(raw, cost5, bits, opts.subpixel, opts.subpixel_fit, opts.subpixel_window_px,
                    opts.subpixel_step_px, opts.subpixel_centre_px)
    keep = np.isfinite(disp) & (peak > opts.uniqueness) & (cost <= opts.max_cost_frac)
    if opts.lr_check_px is not None:
        keep &= raw["lr"] <= opts.lr_check_px
    step_noise = np.sqrt(2.0) * noise_sigma(raw["grey"])
    flat = row_texture(raw["grey"]) <= opts.texture_sigmas * step_noise
    # flat pixels whose 5 x 5 neighbourhood costs about what unrelated codes cost (half the
    # bits on noise; less where ties leave the codes nearly empty, with noise below a grey
    # level): an unmatchable surface where they form a region (an opening drops stray pixels,
    # the peak ratio confirms it below); every pixel whose
    # census window reaches it is rejected too: much of its cost is noise, and its winner
    # leans on whatever textured surface the window also sees (silhouettes against a wall)
    # in the first and last rows half of the paths start afresh: the winner there fits the
    # noise and its cost stays below noise's, so flat pixels in the rows within the opening's
    # half size of the top and bottom count as suspect too; the opening keeps them only where
    # they join an unmatchable region below (above), which then reaches the border
    unrelated = 0.5
    if opts.cost_by_density:
        unrelated = unrelated_cost(raw["code_l"], raw["code_r"], raw["d_int"], min_disp, bits)
    with np.errstate(invalid="ignore"):
        suspect = cost5 > opts.flat_cost_frac * unrelated / 0.5
    del unrelated                   # each full-size map freed once read: the peak RSS at 6 MP
    suspect[:_OPEN_PX // 2] = suspect[-(_OPEN_PX // 2):] = True
    unmatchable = (flat & suspect).astype(np.uint8)
    unmatchable = cv2.morphologyEx(unmatchable, cv2.MORPH_OPEN,
                                   np.ones((_OPEN_PX, _OPEN_PX), np.uint8))
    window = np.ones((opts.census_height_px, opts.census_width_px), np.uint8)
    if opts.region_peak_frac < 1:
        # a region is unmatchable only where the aggregated cost curve is not distinctive
        # either: on noise the winner barely beats the runner-up (peak ratio about 0.1 on the
        # noisy wall, 0.07 on the demo's solid panels), while on a weakly textured surface that
        # SGM matches from its paths the ratio stays high (0.4 to 0.6 on venus's dark painting)
        # although its census cost there comes close to noise's; averaged over the flat pixels
        # of the census window, so that single low-ratio pixels do not count
        unmatchable &= flat_mean(peak, flat, window.shape) < opts.region_peak_frac
    if opts.blank_snr > 0:
        # blank: no horizontal signal above the noise in the census window; its codes then
        # carry noise and bits that agree at every disparity (a lighting gradient across the
        # rows makes the neighbours above darker wherever they are compared), so the winner's
        # cost can stay far below unrelated codes' and only its lack of signal tells. SGM's
        # paths carry a disparity into a blank region from its edges, often rightly (the
        # paths then agree: a distinctive curve); a blank region (5 x 5 opening, connected
        # components) is unmatchable where they do not: the mean peak ratio of its pixels is
        # below blank_peak_frac
        snr_h = horizontal_snr(raw["grey"], window.shape, opts.block_grid_ratio)
        blank = snr_h <= opts.blank_snr
        blank = cv2.morphologyEx(blank.astype(np.uint8), cv2.MORPH_OPEN,
                                 np.ones((_OPEN_PX, _OPEN_PX), np.uint8))
        # blank pixels are those whose whole window is without signal: the surface without
        # signal reaches half a window further (a dilation by the window), and the common
        # dilation below then rejects every pixel whose census window reaches it
        low = low_peak_regions(blank, peak, opts.blank_peak_frac)
        if opts.blank_cost_ref > 0:
            # the regions that pass are judged again by the evidence their own codes carry:
            # where the codes cost little at every disparity (ties on a surface whose noise
            # compression removed) the paths' margin from outside reads as a high peak ratio;
            # data_peak is never above the peak ratio, so the regions already low need no cost
            rest = blank.astype(bool) & ~low
            if rest.any():
                typical = mean_cost(raw["code_l"], raw["code_r"], raw["d_int"], min_disp,
                                    raw["n_disp"], 2, rest) / bits
                blank_peak = np.where(rest, data_peak(peak, cost5, typical,
                                                      opts.blank_cost_ref), peak)
                del typical
                low |= low_peak_regions(rest, blank_peak, opts.blank_peak_frac)
        if opts.row_margin > 0:
            # blank along the row but structured across it (slats, streaks): the codes are
            # far from blank, the peak ratio high from the paths; judged by the codes' own
            # margin 2 px from the winner (core/along_row.py)
            from .along_row import row_aligned_regions

            low |= row_aligned_regions(raw, snr_h, cost5, opts, match_cost)
        unmatchable |= cv2.dilate(low.astype(np.uint8), window)
    unmatchable = cv2.dilate(unmatchable.astype(np.uint8), window).astype(bool)
    keep &= ~unmatchable
    if opts.speckle_px:
        keep &= ~speckles(disp, keep, min_disp, opts.speckle_px)
    disp = np.where(keep, disp, np.float32(np.inf)).astype(np.float32)
    if opts.median_px:
        disp = valid_median(disp, opts.median_px)
    if opts.refine != "parabola":
        from .refine import refine_matches

        disp = refine_matches(opts.refine, raw["grey"], raw["grey_r"], disp)
        keep &= np.isfinite(disp)       # lk-strict drops matches
    # confidence: the peak ratio (how much the runner-up loses) times how far the census cost
    # stays from noise's (half the bits); both 1 for an unambiguous, exact match
    conf = np.clip(peak / 0.5, 0, 1) * np.clip(1 - cost / 0.5, 0, 1)
    conf = np.where(keep, np.maximum(conf, 1e-3), 0).astype(np.float32)
    return disp, conf
