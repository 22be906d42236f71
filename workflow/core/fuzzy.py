"""Fuzzy denoising filter of seed 000 (Chowdhury & Bhuiyan 2013, section 3), and a median.

For each pixel and its ``n x n`` neighbourhood:

1. sort the ``n**2`` grey values;
2. give each value a membership from a Pi-shaped function that is 0 at the lowest and at the
   highest value of the neighbourhood and 1 at the neighbourhood mean;
3. keep the ``2k + 1`` central values of the sorted list (the median and ``k`` on each side);
4. output the kept value with the highest membership.

The Pi function is Zadeh's: two S-shaped (piecewise quadratic) flanks, rising from the minimum
to the mean and falling from the mean to the maximum. A flat neighbourhood (min == max) outputs
its value. Colour images are filtered per channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .options import param

#: Pixels per processing chunk: bounds the ``chunk x n**2`` float32 working arrays.
CHUNK_PIXELS = 1 << 18


@dataclass(frozen=True)
class DenoiseOptions:
    """Options of :func:`denoise` (YAML ``stages.denoise``). OpenCV is imported inside the
    functions, so the stage can declare these without loading it."""

    method: str = param("fuzzy", "filter: fuzzy (seed 000), median or none",
                        choices=("fuzzy", "median", "none"))
    window_px: int = param(3, "window side n (px)", min=3, max=15, odd=True)
    k: int = param(1, "fuzzy filter: central sorted values kept on each side of the median",
                   min=0, max=112)

    def check(self):
        limit = (self.window_px ** 2 - 1) // 2
        if self.k > limit:
            return ("k", f"must be at most (window_px^2 - 1) / 2 = {limit} (got {self.k})",
                    f"use k <= {limit} or a larger window_px")
        return None


def pi_membership(x: np.ndarray, lo: np.ndarray, mid: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Zadeh's Pi function: 0 at ``lo`` and ``hi``, 1 at ``mid``, S-shaped flanks between.

    All arguments broadcast; ``lo <= mid <= hi`` is assumed. Degenerate flanks (``lo == mid`` or
    ``mid == hi``) give 1 at ``mid``.
    """
    x = np.asarray(x, np.float32)
    rising = x <= mid
    a = np.where(rising, lo, mid)
    c = np.where(rising, mid, hi)
    span = np.maximum(c - a, np.float32(1e-12))
    t = np.clip((x - a) / span, 0, 1)
    s = np.where(t <= 0.5, 2 * t * t, 1 - 2 * (1 - t) * (1 - t))  # S(t): 0 -> 1
    m = np.where(rising, s, 1 - s)
    return np.where(c > a, m, np.float32(1)).astype(np.float32)


def _fuzzy_u8(pad: np.ndarray, n: int, k: int) -> np.ndarray:
    """The filter on one uint8 channel padded by ``n // 2``, one pixel at a time (compiled):
    insertion sort of the window, then :func:`pi_membership`'s float32 arithmetic in the same
    order, so the result equals the array version's bit for bit. Compiled on first use."""
    global _FUZZY_U8
    if _FUZZY_U8 is None:
        from numba import njit

        _FUZZY_U8 = njit(cache=True)(_fuzzy_u8_loop)
    return _FUZZY_U8(pad, n, k)


_FUZZY_U8 = None


def _fuzzy_u8_loop(pad, n, k):
    h, w = pad.shape[0] - (n - 1), pad.shape[1] - (n - 1)
    n2 = n * n
    med = n2 // 2
    out = np.empty((h, w), np.uint8)
    vals = np.empty(n2, np.int32)
    one, two, tiny = np.float32(1.0), np.float32(2.0), np.float32(1e-12)
    for y in range(h):
        for x in range(w):
            m = 0
            total = 0
            for dy in range(n):
                for dx in range(n):
                    v = np.int32(pad[y + dy, x + dx])
                    total += v
                    j = m
                    while j > 0 and vals[j - 1] > v:
                        vals[j] = vals[j - 1]
                        j -= 1
                    vals[j] = v
                    m += 1
            lo, hi = np.float32(vals[0]), np.float32(vals[n2 - 1])
            mid = np.float32(np.float64(total) / n2)
            best, pick = np.float32(-1.0), 0
            for j in range(med - k, med + k + 1):
                xv = np.float32(vals[j])
                rising = xv <= mid
                a = lo if rising else mid
                c = mid if rising else hi
                span = max(c - a, tiny)
                t = min(max((xv - a) / span, np.float32(0.0)), one)
                sv = two * t * t if t <= 0.5 else one - two * (one - t) * (one - t)
                mv = (sv if rising else one - sv) if c > a else one
                if mv > best:
                    best, pick = mv, vals[j]
            out[y, x] = pick
    return out


def _fuzzy_channel(img: np.ndarray, window_px: int, k: int) -> np.ndarray:
    import cv2

    h, w = img.shape
    r = window_px // 2
    if img.dtype == np.uint8:
        return _fuzzy_u8(cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REFLECT_101),
                         window_px, k)
    n2 = window_px * window_px
    med = n2 // 2
    kth = np.arange(med - k, med + k + 1)
    pad = cv2.copyMakeBorder(img, r, r, r, r, cv2.BORDER_REFLECT_101)
    win = sliding_window_view(pad, (window_px, window_px))  # (H, W, n, n) view, no copy
    out = np.empty((h, w), img.dtype)
    rows = max(1, CHUNK_PIXELS // max(w, 1))
    for y0 in range(0, h, rows):  # chunks of rows bound memory; the work inside is vectorised
        vals = win[y0:y0 + rows].reshape(-1, w, n2)  # copy in the input dtype (uint8: small)
        lo = vals.min(axis=2, keepdims=True).astype(np.float32)
        hi = vals.max(axis=2, keepdims=True).astype(np.float32)
        mean = vals.mean(axis=2, keepdims=True, dtype=np.float32)
        central = np.partition(vals, kth, axis=2)[:, :, kth].astype(np.float32)  # sorted
        memb = pi_membership(central, lo, mean, hi)
        pick = np.argmax(memb, axis=2)[..., None]
        out[y0:y0 + rows] = np.take_along_axis(central, pick, axis=2)[..., 0].astype(img.dtype)
    return out


def fuzzy_denoise(image: np.ndarray, window_px: int = DenoiseOptions.window_px,
                  k: int = DenoiseOptions.k) -> np.ndarray:
    """Seed 000's fuzzy filter.

    Parameters
    ----------
    image : (H, W) or (H, W, C) uint8 (or float) image.
    window_px : odd neighbourhood side ``n`` (>= 3).
    k : central values kept on each side of the median, ``0 <= k <= (n**2 - 1) / 2``;
        ``k = 0`` is the median filter.

    Returns
    -------
    Array of the same shape and dtype.
    """
    if window_px < 3 or window_px % 2 == 0:
        raise ValueError(f"window_px must be odd and >= 3 (got {window_px})")
    if not 0 <= k <= (window_px * window_px - 1) // 2:
        raise ValueError(f"k must be in [0, {(window_px * window_px - 1) // 2}] (got {k})")
    if image.ndim == 2:
        return _fuzzy_channel(image, window_px, k)
    return np.dstack([_fuzzy_channel(np.ascontiguousarray(image[:, :, c]), window_px, k)
                      for c in range(image.shape[2])])


def median_denoise(image: np.ndarray, window_px: int = DenoiseOptions.window_px) -> np.ndarray:
    """Median over a ``window_px`` square (OpenCV; uint8 for windows above 5)."""
    if window_px < 3 or window_px % 2 == 0:
        raise ValueError(f"window_px must be odd and >= 3 (got {window_px})")
    import cv2

    return cv2.medianBlur(image, window_px)


def denoise(image: np.ndarray, method: str, window_px: int = DenoiseOptions.window_px,
            k: int = DenoiseOptions.k) -> np.ndarray:
    """``method`` "fuzzy", "median" or "none" (returns the input unchanged)."""
    if method == "fuzzy":
        return fuzzy_denoise(image, window_px, k)
    if method == "median":
        return median_denoise(image, window_px)
    if method == "none":
        return image
    raise ValueError(f"unknown denoise method {method!r}; choose fuzzy, median or none")
